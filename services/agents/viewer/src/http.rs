//! The HTTP side: binds a loopback address (others only with `allow_remote`), serves the page (`/`), the state
//! as JSON (`/state`), the viewer's own load (`/status`), single pictures (`/frame.jpg`), and two kinds of live
//! stream: server-sent events for the state (`/events`) and MJPEG for the picture (`/stream.mjpg`).
//!
//! It runs on one thread of its own (hyper on a single-threaded tokio runtime), so a thousand idle browsers
//! cost no threads. Each stream is a small task that sends the newest value and waits; it holds a place in the
//! hub's bounded count until the browser goes away, which shows as the response body being dropped.

use std::convert::Infallible;
use std::net::{IpAddr, SocketAddr, TcpListener};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use bytes::Bytes;
use http_body_util::combinators::BoxBody;
use http_body_util::{BodyExt, Full};
use hyper::body::{Body, Frame, Incoming};
use hyper::header::{HeaderValue, CACHE_CONTROL, CONTENT_TYPE, HOST, RETRY_AFTER};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::sync::{mpsc, Semaphore};

use crate::hub::{FrameRx, Hub, StateRx, StreamSlot};
use crate::ViewerError;

/// The page, with its script and style inline: one file, nothing fetched from anywhere else.
pub const PAGE: &str = include_str!("page.html");

/// A state event at least this often, so a vanished browser is noticed.
const KEEPALIVE: Duration = Duration::from_secs(5);
const BOUNDARY: &str = "whatisthisframe";

type Reply = Response<BoxBody<Bytes, Infallible>>;

/// Checks the address to listen on: loopback, or anything with `allow_remote`.
pub fn check_bind(ip: IpAddr, allow_remote: bool) -> Result<IpAddr, ViewerError> {
    if ip.is_loopback() || allow_remote {
        Ok(ip)
    } else {
        Err(ViewerError::RemoteRefused { addr: ip })
    }
}

/// Listens on `addr` (port 0 picks a free port); the listener and the address it got.
pub fn bind(addr: SocketAddr) -> Result<(TcpListener, SocketAddr), ViewerError> {
    let listener = TcpListener::bind(addr).map_err(|e| match e.kind() {
        std::io::ErrorKind::AddrInUse => ViewerError::PortInUse { addr },
        _ => ViewerError::Listen { addr, source: e },
    })?;
    let local = listener
        .local_addr()
        .and_then(|a| listener.set_nonblocking(true).map(|()| a))
        .map_err(|e| ViewerError::Listen { addr, source: e })?;
    Ok((listener, local))
}

/// Listens on `addr`, or, when `or_free` and its port is taken, on a free port of the same address: several
/// domains on one machine then each get a viewer (the address is printed, and `supervisor status` shows it).
pub fn bind_or_free(
    addr: SocketAddr,
    or_free: bool,
) -> Result<(TcpListener, SocketAddr), ViewerError> {
    match bind(addr) {
        Err(ViewerError::PortInUse { .. }) if or_free => {
            tracing::info!(
                "{addr} is in use (another domain's viewer?): taking a free port instead"
            );
            bind(SocketAddr::new(addr.ip(), 0))
        }
        other => other,
    }
}

/// Serving options.
#[derive(Clone, Copy, Debug)]
pub struct ServeOptions {
    /// Answer requests whose `Host` is not a loopback name (only with `--allow-remote`).
    pub allow_remote: bool,
    /// How long a client has to send a request's headers before it is disconnected.
    pub header_timeout: Duration,
    /// Connections served at once; one more is answered 503 and closed.
    pub max_connections: usize,
}

/// Starts the HTTP thread, which serves `listener` for the rest of the process.
pub fn serve(listener: TcpListener, hub: Arc<Hub>, opts: ServeOptions) -> std::io::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()?;
    let listener = {
        let _in_runtime = rt.enter();
        tokio::net::TcpListener::from_std(listener)?
    };
    std::thread::Builder::new()
        .name("http".into())
        .spawn(move || rt.block_on(accept(listener, hub, opts)))?;
    Ok(())
}

async fn accept(listener: tokio::net::TcpListener, hub: Arc<Hub>, opts: ServeOptions) {
    // Every connection holds a permit until it ends: half-sent requests cannot use up the process's file
    // descriptors, and whatever the load, the viewer keeps a few to answer with.
    let permits = Arc::new(Semaphore::new(opts.max_connections));
    loop {
        let (sock, peer) = match listener.accept().await {
            Ok(c) => c,
            Err(e) => {
                // Out of file descriptors and the like: wait for some to be freed rather than spin.
                tracing::warn!("cannot accept a connection: {e}");
                tokio::time::sleep(Duration::from_millis(200)).await;
                continue;
            }
        };
        let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
            refuse(sock, opts.max_connections);
            continue;
        };
        let hub = Arc::clone(&hub);
        tokio::spawn(async move {
            let _permit = permit;
            let service = hyper::service::service_fn(move |rq| {
                let hub = Arc::clone(&hub);
                async move { Ok::<_, Infallible>(handle(rq, &hub, opts)) }
            });
            // The header timeout needs hyper's timer; without one a client that never finishes its request
            // held its connection for good.
            if let Err(e) = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(opts.header_timeout)
                .serve_connection(TokioIo::new(sock), service)
                .await
            {
                tracing::debug!("connection from {peer} ended: {e}");
            }
        });
    }
}

/// Answers a connection over the limit with a 503, without waiting for its request, and closes it.
fn refuse(sock: tokio::net::TcpStream, max: usize) {
    static LOGGED: AtomicBool = AtomicBool::new(false);
    if !LOGGED.swap(true, Ordering::Relaxed) {
        tracing::warn!("refusing connections: {max} are open already (--max-connections)");
    }
    // Best effort and never waiting: a client that cannot take these bytes at once just sees the close.
    let _ = sock.try_write(
        b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nRetry-After: 5\r\nConnection: close\r\n\r\n",
    );
}

fn full(status: StatusCode, content_type: &'static str, body: impl Into<Bytes>) -> Reply {
    let mut r = Response::new(Full::new(body.into()).boxed());
    *r.status_mut() = status;
    let h = r.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

fn text(status: StatusCode, body: &'static str) -> Reply {
    full(status, "text/plain; charset=utf-8", body)
}

/// Whether the request names this machine: a page on another site must not be able to read the camera through
/// a browser that happens to run here (DNS rebinding).
fn host_is_local(rq: &Request<Incoming>) -> bool {
    let Some(host) = rq.headers().get(HOST).and_then(|h| h.to_str().ok()) else {
        return true;
    };
    let name = if let Some(rest) = host.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        host.rsplit_once(':').map_or(host, |(n, _)| n)
    };
    name.eq_ignore_ascii_case("localhost")
        || name.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

fn handle(rq: Request<Incoming>, hub: &Arc<Hub>, opts: ServeOptions) -> Reply {
    if !opts.allow_remote && !host_is_local(&rq) {
        return text(
            StatusCode::FORBIDDEN,
            "this viewer answers only to localhost\n",
        );
    }
    if rq.method() != Method::GET && rq.method() != Method::HEAD {
        return text(StatusCode::METHOD_NOT_ALLOWED, "only GET\n");
    }
    match rq.uri().path() {
        "/" | "/index.html" => full(StatusCode::OK, "text/html; charset=utf-8", PAGE),
        "/state" => match hub.state() {
            Some(s) => full(StatusCode::OK, "application/json", s.as_bytes().to_vec()),
            None => text(StatusCode::SERVICE_UNAVAILABLE, "no state yet\n"),
        },
        "/status" => full(
            StatusCode::OK,
            "application/json",
            format!(
                "{{\"streams\":{},\"max_streams\":{},\"frames_wanted\":{}}}",
                hub.streams(),
                hub.max_streams(),
                hub.frames_wanted()
            ),
        ),
        "/frame.jpg" => {
            hub.want_snapshot();
            match hub.frame() {
                Some(j) => full(StatusCode::OK, "image/jpeg", j.bytes.clone()),
                None => text(StatusCode::NOT_FOUND, "no camera frame yet\n"),
            }
        }
        "/events" => stream(hub, false),
        "/stream.mjpg" => stream(hub, true),
        _ => text(StatusCode::NOT_FOUND, "not found: try /\n"),
    }
}

/// A response body fed by a task through a channel of one: the task waits while the browser is slow, and ends
/// when the browser goes away (the body, and with it the receiver and the stream's place, are dropped).
struct ChannelBody {
    rx: mpsc::Receiver<Bytes>,
    _slot: StreamSlot,
}

impl Body for ChannelBody {
    type Data = Bytes;
    type Error = Infallible;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Infallible>>> {
        self.rx.poll_recv(cx).map(|b| b.map(|b| Ok(Frame::data(b))))
    }
}

fn stream(hub: &Arc<Hub>, frames: bool) -> Reply {
    let Some(slot) = hub.open_stream(frames) else {
        tracing::warn!(
            "refused a stream: {} already open (--max-streams)",
            hub.max_streams()
        );
        let mut r = text(
            StatusCode::SERVICE_UNAVAILABLE,
            "too many live viewers; close another page or raise --max-streams\n",
        );
        r.headers_mut()
            .insert(RETRY_AFTER, HeaderValue::from_static("5"));
        return r;
    };
    let (tx, rx) = mpsc::channel(1);
    let content_type = if frames {
        tokio::spawn(send_frames(tx, hub.subscribe_frames()));
        "multipart/x-mixed-replace; boundary=whatisthisframe"
    } else {
        tokio::spawn(send_events(tx, hub.subscribe_state()));
        "text/event-stream"
    };
    let mut r = Response::new(ChannelBody { rx, _slot: slot }.boxed());
    let h = r.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

/// Waits for a change, sending `idle` every [`KEEPALIVE`] meanwhile; false when the stream is over.
async fn next_change<T>(
    rx: &mut tokio::sync::watch::Receiver<T>,
    tx: &mpsc::Sender<Bytes>,
    idle: impl Fn() -> Bytes,
) -> bool {
    loop {
        match tokio::time::timeout(KEEPALIVE, rx.changed()).await {
            Ok(Ok(())) => return true,
            Ok(Err(_)) => return false,
            Err(_) => {
                if tx.send(idle()).await.is_err() {
                    return false;
                }
            }
        }
    }
}

async fn send_events(tx: mpsc::Sender<Bytes>, mut rx: StateRx) {
    if tx
        .send(Bytes::from_static(b"retry: 1000\n\n"))
        .await
        .is_err()
    {
        return;
    }
    loop {
        let state = rx.borrow_and_update().clone();
        if let Some(s) = state {
            // The JSON is one line (serde_json without pretty printing), as one `data:` field needs.
            if tx.send(format!("data: {s}\n\n").into()).await.is_err() {
                return;
            }
        }
        if !next_change(&mut rx, &tx, || Bytes::from_static(b": keepalive\n\n")).await {
            return;
        }
    }
}

async fn send_frames(tx: mpsc::Sender<Bytes>, mut rx: FrameRx) {
    loop {
        // Only the newest picture is taken: a slow browser gets fewer frames, never a backlog.
        let frame = rx.borrow_and_update().clone();
        if let Some(j) = frame {
            let head = format!(
                "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                j.bytes.len()
            );
            let mut part = Vec::with_capacity(head.len() + j.bytes.len() + 2);
            part.extend_from_slice(head.as_bytes());
            part.extend_from_slice(&j.bytes);
            part.extend_from_slice(b"\r\n");
            if tx.send(part.into()).await.is_err() {
                return;
            }
        }
        // Before the first picture, blank lines are the multipart preamble; after it the last picture is sent
        // again by the loop once the wait gives up, so a vanished browser is still noticed.
        let sent_any = rx.borrow().is_some();
        let idle = || Bytes::from_static(b"\r\n");
        if sent_any {
            match tokio::time::timeout(KEEPALIVE, rx.changed()).await {
                Ok(Ok(())) | Err(_) => {}
                Ok(Err(_)) => return,
            }
        } else if !next_change(&mut rx, &tx, idle).await {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_without_allow_remote() {
        let lo: IpAddr = "127.0.0.1".parse().unwrap();
        let any: IpAddr = "0.0.0.0".parse().unwrap();
        let v6: IpAddr = "::1".parse().unwrap();
        assert!(check_bind(lo, false).is_ok());
        assert!(check_bind(v6, false).is_ok());
        assert!(matches!(
            check_bind(any, false),
            Err(ViewerError::RemoteRefused { .. })
        ));
        assert!(check_bind(any, true).is_ok());
    }

    #[test]
    fn a_taken_port_is_reported_as_such() {
        let (_listener, addr) = bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let err = bind(addr).err().unwrap();
        assert!(matches!(err, ViewerError::PortInUse { .. }), "{err}");
        assert!(err.to_string().contains("--port"));
    }
}
