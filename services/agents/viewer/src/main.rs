//! `viewer`: serves the robot's page on a local address — the camera picture with the name over it, the face,
//! the dialogue and the blackboard's entries — and keeps it live while agents come and go.

use std::io::Write;
use std::net::{IpAddr, SocketAddr};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use blackboard::{agent, AgentArgs};
use clap::Parser;
use viewer::board_loop::{AgentOptions, ViewerAgent};
use viewer::encode::JpegOptions;
use viewer::http::{self, ServeOptions};
use viewer::hub::Hub;
use viewer::state::PageState;
use viewer::{ViewerError, CONFIG_EXIT};

/// Shows what the robot sees, says and hears as a local web page.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// TCP port (0: any free port; the address is printed on stdout).
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// When --port is taken (another domain's viewer), listen on a free port instead of failing.
    #[arg(long)]
    or_free_port: bool,
    /// Address to listen on; only loopback addresses unless --allow-remote.
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// Allow a non-loopback --bind: other machines can then watch the camera.
    #[arg(long)]
    allow_remote: bool,
    /// Pictures per second sent to browsers at most.
    #[arg(long, default_value_t = 10.0, value_parser = parse_fps)]
    fps: f64,
    /// JPEG quality, 1–100.
    #[arg(long, default_value_t = 75, value_parser = clap::value_parser!(u8).range(1..=100))]
    quality: u8,
    /// Frames wider than this are scaled down for the page.
    #[arg(long, default_value_t = 960, value_parser = clap::value_parser!(u32).range(16..))]
    max_width: u32,
    /// Live streams (events and pictures, two per open page) served at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=1024))]
    max_streams: u32,
    /// Seconds a client has to send a request's headers; a slower one is disconnected.
    #[arg(long, default_value_t = 10.0, value_parser = parse_timeout)]
    header_timeout: f64,
    /// Connections open at once (live streams included); one more is refused at once.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(2..=4096))]
    max_connections: u32,
}

fn parse_timeout(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if (0.1..=3600.0).contains(&x) => Ok(x),
        _ => Err(format!(
            "{s:?} is not a number of seconds between 0.1 and 3600"
        )),
    }
}

fn parse_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if (0.1..=60.0).contains(&x) => Ok(x),
        _ => Err(format!(
            "{s:?} is not a picture rate between 0.1 and 60 per second"
        )),
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let config = e
                .downcast_ref::<ViewerError>()
                .is_some_and(ViewerError::is_configuration);
            // One line: the supervisor shows a log's last line as the reason. A configuration error is not a
            // bug, so it never gets a backtrace; anything else gets one only when RUST_BACKTRACE asks for it
            // (anyhow captured it then).
            if config || !backtrace_wanted() {
                eprintln!("viewer: {e:#}");
            } else {
                eprintln!("viewer: {e:?}");
            }
            if config {
                ExitCode::from(CONFIG_EXIT)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn backtrace_wanted() -> bool {
    ["RUST_LIB_BACKTRACE", "RUST_BACKTRACE"]
        .iter()
        .any(|v| std::env::var(v).is_ok_and(|v| v != "0"))
}

fn run(args: Args) -> anyhow::Result<()> {
    let program = agent::start("viewer", &args.common)?;
    let domain = program.domain();
    let ip = http::check_bind(args.bind, args.allow_remote)?;
    let (listener, addr) = http::bind_or_free(SocketAddr::new(ip, args.port), args.or_free_port)?;

    let hub = Hub::new(args.max_streams as usize);
    hub.publish_state(serde_json::to_string(&PageState::waiting(domain.name()))?);
    http::serve(
        listener,
        hub.clone(),
        ServeOptions {
            allow_remote: args.allow_remote,
            header_timeout: Duration::from_secs_f64(args.header_timeout),
            max_connections: args.max_connections as usize,
        },
    )
    .context("cannot start the HTTP threads")?;
    let url = match addr {
        SocketAddr::V6(a) => format!("http://[{}]:{}/", a.ip(), a.port()),
        SocketAddr::V4(a) => format!("http://{a}/"),
    };
    // The address goes to stdout (for scripts and tests, which may ask for port 0); the rest is logged.
    println!("{url}");
    std::io::stdout().flush().ok();
    tracing::info!("viewer: serving {url} for domain {domain}");

    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let agent = ViewerAgent::new(
        &space,
        hub.clone(),
        AgentOptions {
            fps: args.fps,
            jpeg: JpegOptions {
                quality: args.quality,
                max_width: args.max_width,
            },
        },
    )?;
    agent.run()?;
    tracing::info!("viewer: stopped");
    Ok(())
}
