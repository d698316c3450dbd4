//! `dialogue`: watches the robot's dialogue on the blackboard and prints each exchange with its timings; with
//! `--scenario` it judges a replay against the expected replies and exits 0 only when every one was right.
//!
//! Exit codes: 0 followed (and passed), 1 a scenario step went wrong or never came, 2 could not follow at all.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use blackboard::{agent, AgentArgs, Flow, PayloadReader, Space, Waiter};
use clap::Parser;
use dialogue_follower::{Exchange, Follower, Judgement, Scenario, Summary};
use serde::Serialize;
use shared::value::ValueKind;
use shared::{clock, keys, Audio, Value};

/// Follows `audio`, `text`, `dialogue` and `speaking`; prints heard → replied with timings.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// Judge the dialogue against this replay scenario (scenario.json of scripts/make-scenario).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Stop after this many seconds [default: with --scenario its length + 60 s, else never].
    #[arg(long)]
    timeout: Option<f64>,
    /// With --scenario: seconds to keep listening after the last step's reply, for replies nobody asked for.
    #[arg(long, default_value_t = 3.0)]
    settle: f64,
    /// Seconds to wait for the blackboard daemon.
    #[arg(long, default_value_t = 30.0)]
    wait: f64,
    /// Print one JSON object at the end (exchanges, verdict, latencies) instead of the closing table.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    // 2: it could not follow at all, which a scenario step that went wrong (1) must not be taken for.
    agent::exit_with("dialogue", run(&Args::parse()), |_| 2)
}

/// The newest seq of each followed key already fed to the follower.
#[derive(Default)]
struct Seen {
    audio: u64,
    text: u64,
    dialogue: u64,
    speaking: u64,
}

/// One write observed, put in time order before it is fed.
enum Event {
    Utterance(u64, u64),
    Text(String),
    Dialogue(String),
    Speaking(bool),
}

struct Watch<'s> {
    space: &'s Space,
    audio: PayloadReader<'s, Audio>,
    seen: Seen,
    follower: Follower,
    exchanges: Vec<Exchange>,
    started_ns: u64,
    json: bool,
}

impl<'s> Watch<'s> {
    /// Feeds every write not seen yet, oldest first: triggers of different keys may be handled in any order.
    fn sync(&mut self) {
        let mut events: Vec<(u64, Event)> = Vec::new();
        if let Some(slot) = self.space.entry(keys::AUDIO) {
            if slot.header.seq != self.seen.audio {
                self.seen.audio = slot.header.seq;
                if let Ok(Some(view)) = self.audio.latest() {
                    // The controller's guard is a single silent sample, not an utterance.
                    if view.data().len() > 1 {
                        let h = *view.header();
                        events.push((
                            view.entry().written_ns,
                            Event::Utterance(h.start_ns, h.end_ns),
                        ));
                    }
                }
            }
        }
        for (key, last) in [
            (keys::TEXT, &mut self.seen.text),
            (keys::DIALOGUE, &mut self.seen.dialogue),
            (keys::SPEAKING, &mut self.seen.speaking),
        ] {
            let Some(slot) = self.space.entry(key) else {
                continue;
            };
            if slot.header.seq == *last {
                continue;
            }
            *last = slot.header.seq;
            let written = slot.header.written_ns;
            let event = match (key, slot.header.kind()) {
                (keys::TEXT, ValueKind::Text) => {
                    Event::Text(String::from_utf8_lossy(slot.value.as_bytes()).into_owned())
                }
                (keys::DIALOGUE, ValueKind::Text) => {
                    Event::Dialogue(String::from_utf8_lossy(slot.value.as_bytes()).into_owned())
                }
                (keys::SPEAKING, _) => match Value::decode(slot.header.kind(), &slot.value) {
                    Some(Value::Bool(b)) => Event::Speaking(b),
                    _ => continue,
                },
                _ => continue,
            };
            events.push((written, event));
        }
        events.sort_by_key(|(t, _)| *t);
        for (t, event) in events {
            match event {
                Event::Utterance(start, end) => self.follower.utterance(start, end),
                Event::Text(text) => self.follower.transcript(t, &text),
                Event::Dialogue(line) => {
                    for e in self.follower.dialogue(t, &line) {
                        self.done(e);
                    }
                }
                Event::Speaking(b) => {
                    if let Some(e) = self.follower.speaking(t, b) {
                        self.done(e);
                    }
                }
            }
        }
    }

    fn done(&mut self, e: Exchange) {
        if !self.json {
            println!("{}", line(&e, self.started_ns));
        }
        self.exchanges.push(e);
    }
}

fn line(e: &Exchange, started_ns: u64) -> String {
    let at = e.at.decided_ns.saturating_sub(started_ns) as f64 / 1e9;
    let replied = if e.replied.is_empty() {
        "(not a command: no reply)".to_owned()
    } else {
        format!("{:?}", e.replied)
    };
    let timing = |label: &str, v: Option<f64>| {
        v.map(|ms| format!("{label} {ms:.0} ms"))
            .unwrap_or_default()
    };
    let timings: Vec<String> = [
        timing("transcript", e.transcribe_ms()),
        timing("answer started", e.answer_ms()),
    ]
    .into_iter()
    .filter(|s| !s.is_empty())
    .collect();
    let timings = if timings.is_empty() {
        String::new()
    } else {
        format!("   [after the end of speech: {}]", timings.join(", "))
    };
    format!("[{at:7.1} s] heard {:?} → {replied}{timings}", e.heard)
}

/// What `--json` prints.
#[derive(Serialize)]
struct Report<'a> {
    exchanges: &'a [Exchange],
    judgement: Option<&'a Judgement>,
    answer_latency_ms: Option<Summary>,
    transcript_latency_ms: Option<Summary>,
}

fn run(args: &Args) -> anyhow::Result<bool> {
    let program = agent::start("dialogue", &args.common)?;
    let scenario = args.scenario.as_deref().map(Scenario::load).transpose()?;
    if args.timeout.is_some_and(|t| t.is_nan() || t <= 0.0) {
        anyhow::bail!("--timeout must be a positive number of seconds");
    }
    let Some(space) = program
        .connect_with(|b| b.wait_for_daemon(Some(Duration::from_secs_f64(args.wait.max(0.0)))))?
    else {
        // Stopped before the dialogue could be followed: nothing was judged.
        return Ok(false);
    };
    let domain = program.domain();
    let timeout = args
        .timeout
        .or_else(|| scenario.as_ref().map(|s| s.duration_s() + 60.0))
        .map(Duration::from_secs_f64);
    let mut waiter = Waiter::new();
    for key in [keys::AUDIO, keys::TEXT, keys::DIALOGUE, keys::SPEAKING] {
        waiter.add_trigger(space.trigger(key)?);
    }
    waiter.add_timer(Duration::from_millis(200));
    let mut watch = Watch {
        space: &space,
        audio: space.payload_reader::<Audio>(keys::AUDIO)?,
        seen: Seen::default(),
        follower: Follower::new(),
        exchanges: Vec::new(),
        started_ns: clock::now_ns(),
        json: args.json,
    };
    // What is on the blackboard already belongs to an earlier dialogue — also a reply still waiting for its
    // speech (a daemon restores the last `dialogue` line from its snapshot), which would otherwise be reported
    // with the first new exchange.
    watch.sync();
    watch.exchanges.clear();
    watch.follower = Follower::new();
    tracing::info!("following the dialogue on {domain}");
    if !args.json {
        match &scenario {
            Some(s) => println!(
                "following the dialogue on {domain}: {} steps of {:.0} s ({:.0} s)",
                s.steps.len(),
                s.step_seconds,
                s.duration_s()
            ),
            None => println!("following the dialogue on {domain} (Ctrl-C to stop)"),
        }
    }
    let started = Instant::now();
    let mut complete_at: Option<Instant> = None;
    let steps = scenario.as_ref().map(|s| s.steps.len());
    let patience = Duration::from_secs(3).as_nanos() as u64;
    waiter.run(|_| {
        watch.sync();
        if let Some(e) = watch.follower.overdue(clock::now_ns(), patience) {
            watch.done(e);
        }
        if let Some(n) = steps {
            if watch.exchanges.len() >= n && complete_at.is_none() {
                complete_at = Some(Instant::now());
            }
        }
        let settled = complete_at.is_some_and(|t| t.elapsed().as_secs_f64() >= args.settle);
        let timed_out = timeout.is_some_and(|t| started.elapsed() >= t);
        if settled || timed_out {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    let judgement = scenario.as_ref().map(|s| s.judge(&watch.exchanges));
    let answers: Vec<f64> = watch
        .exchanges
        .iter()
        .filter_map(Exchange::answer_ms)
        .collect();
    let transcripts: Vec<f64> = watch
        .exchanges
        .iter()
        .filter_map(Exchange::transcribe_ms)
        .collect();
    let report = Report {
        exchanges: &watch.exchanges,
        judgement: judgement.as_ref(),
        answer_latency_ms: Summary::of(&answers),
        transcript_latency_ms: Summary::of(&transcripts),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_summary(&report);
    }
    Ok(judgement.is_none_or(|j| j.passed))
}

fn print_summary(report: &Report) {
    println!();
    if let Some(j) = report.judgement {
        println!(
            "{:>4}  {:<24} {:<26} {:<26} verdict",
            "step", "said", "expected", "replied"
        );
        for s in &j.steps {
            println!(
                "{:>4}  {:<24} {:<26} {:<26} {}",
                s.step,
                s.say,
                s.expect.join(" | "),
                s.got.as_deref().unwrap_or("(no reply)"),
                if s.right { "right" } else { "WRONG" }
            );
        }
        for e in &j.extra {
            println!(
                "extra exchange nobody asked for: heard {:?} → {:?}",
                e.heard, e.replied
            );
        }
        let right = j.steps.iter().filter(|s| s.right).count();
        println!(
            "{right}/{} replies right{}: {}",
            j.steps.len(),
            if j.extra.is_empty() {
                ""
            } else {
                ", with extra exchanges"
            },
            if j.passed { "PASSED" } else { "FAILED" }
        );
    }
    if let Some(s) = report.answer_latency_ms {
        println!("end of speech → start of the spoken answer: {s}");
    }
    if let Some(s) = report.transcript_latency_ms {
        println!("end of speech → transcript on the blackboard: {s}");
    }
}
