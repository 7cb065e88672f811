//! `GET /metrics` (Prometheus text) and `GET /health` (JSON) over HTTP/1.1, served by hyper,
//! and the live view ([`super::live`]) when the daemon has one: the status page at `/` (one
//! self-contained HTML document, [`PAGE`]: its script, styles and drawings inline, nothing
//! fetched from elsewhere), its JSON at `/live.json`, and the PNG images `/live/aop.png`,
//! `/live/dop.png`, `/live/residual.png` and `/live/raw.png` (the raw mosaic). Every request
//! of the live view keeps the images coming for [`super::live::WANTED_FOR`]; an image not
//! rendered yet is 503.
//!
//! One request per connection (`Connection: close`), answered also to a client that shuts
//! its sending side after the request. hyper parses the request: a head larger
//! than [`MAX_REQUEST`] bytes gets 431, a malformed one 400; other paths are 404, other methods
//! 405. The request head must arrive within [`HEAD_TIMEOUT`] of the connection opening, and a
//! connection may stay open at most [`CONNECTION_TIMEOUT`] in all; slower clients are cut off.
//! At most [`MAX_CONNECTIONS`] connections are served at once and at most [`MAX_PER_PEER`]
//! from one IP address, so that one peer sending its request a byte at a time (slowloris)
//! cannot starve the probes of others; connections beyond either cap are closed at once and
//! counted (`skycompass_http_refused_total`), with at most one warning per 10 s.
//!
//! [`MemoryServer`] is the same server on in-memory connections, for tests and fuzzing.

use super::nmea_out::RateLimit;
use super::{Health, Shared};
use crate::service::metrics::Metrics;
use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::header::{HeaderValue, ALLOW, CACHE_CONTROL, CONTENT_TYPE};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::HashMap;
use std::convert::Infallible;
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, DuplexStream};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::task::{JoinHandle, JoinSet};

/// Largest request head, bytes (hyper's smallest read buffer).
pub const MAX_REQUEST: usize = 8 * 1024;
/// Time allowed for the request head to arrive, from the connection opening.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest a connection may stay open, response included.
pub const CONNECTION_TIMEOUT: Duration = Duration::from_secs(10);
/// Connections served at once.
pub const MAX_CONNECTIONS: usize = 32;
/// Connections served at once from one IP address.
pub const MAX_PER_PEER: usize = 8;

/// Limits of one server (the constants above by default).
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// [`HEAD_TIMEOUT`].
    pub head_timeout: Duration,
    /// [`CONNECTION_TIMEOUT`].
    pub connection_timeout: Duration,
    /// [`MAX_CONNECTIONS`].
    pub max_connections: usize,
    /// [`MAX_PER_PEER`].
    pub max_per_peer: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            head_timeout: HEAD_TIMEOUT,
            connection_timeout: CONNECTION_TIMEOUT,
            max_connections: MAX_CONNECTIONS,
            max_per_peer: MAX_PER_PEER,
        }
    }
}

type Reply = Response<Full<Bytes>>;

/// The status page.
pub const PAGE: &str = include_str!("live_page.html");

fn reply(status: StatusCode, content_type: &'static str, body: impl Into<Bytes>) -> Reply {
    let mut r = Response::new(Full::new(body.into()));
    *r.status_mut() = status;
    let h = r.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

fn text(status: StatusCode, body: &str) -> Reply {
    reply(status, "text/plain; charset=utf-8", format!("{body}\n"))
}

/// The response to a request.
pub(crate) fn respond<B>(req: &Request<B>, shared: &Shared, stale: Duration) -> Reply {
    if req.method() != Method::GET && req.method() != Method::HEAD {
        let mut r = text(StatusCode::METHOD_NOT_ALLOWED, "method not allowed");
        r.headers_mut()
            .insert(ALLOW, HeaderValue::from_static("GET, HEAD"));
        return r;
    }
    match req.uri().path() {
        "/metrics" => reply(
            StatusCode::OK,
            "text/plain; version=0.0.4; charset=utf-8",
            shared.metrics.render(),
        ),
        "/health" => {
            let h = shared.health.report(stale);
            let status = if h.status == super::HealthStatus::Ok {
                StatusCode::OK
            } else {
                StatusCode::SERVICE_UNAVAILABLE
            };
            let mut body = serde_json::to_string(&h).unwrap_or_else(|_| "{}".into());
            body.push('\n');
            reply(status, "application/json", body)
        }
        path => match &shared.live {
            Some(live) => live_view(path, live, shared),
            None => text(StatusCode::NOT_FOUND, "not found"),
        },
    }
}

/// The live view's routes.
fn live_view(path: &str, live: &super::live::LiveState, shared: &Shared) -> Reply {
    let image = |pick: fn(&super::live::LiveImages) -> Option<Bytes>| match live
        .images()
        .as_deref()
        .and_then(pick)
    {
        Some(png) => reply(StatusCode::OK, "image/png", png),
        None => text(StatusCode::SERVICE_UNAVAILABLE, "no image yet"),
    };
    match path {
        "/" => reply(StatusCode::OK, "text/html; charset=utf-8", PAGE),
        "/live.json" => {
            live.want(false);
            let latest = shared
                .latest
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone();
            let body = live.status_json(latest.as_deref(), shared.health.source_state());
            reply(StatusCode::OK, "application/json", body)
        }
        "/live/aop.png" => {
            live.want(false);
            image(|i| Some(i.aop.clone()))
        }
        "/live/dop.png" => {
            live.want(false);
            image(|i| Some(i.dop.clone()))
        }
        "/live/residual.png" => {
            live.want(false);
            image(|i| i.residual.clone())
        }
        "/live/raw.png" => {
            live.want(true);
            image(|i| i.raw.as_ref().map(|r| r.1.clone()))
        }
        _ => text(StatusCode::NOT_FOUND, "not found"),
    }
}

/// Open connections per peer address; a slot is given back when its [`PeerSlot`] drops.
#[derive(Debug, Default)]
struct Peers(Mutex<HashMap<IpAddr, usize>>);

/// One connection's place in [`Peers`].
struct PeerSlot(Arc<Peers>, IpAddr);

impl Peers {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<IpAddr, usize>> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A slot for `ip` unless it already holds `max`.
    fn take(self: &Arc<Self>, ip: IpAddr, max: usize) -> Option<PeerSlot> {
        let mut m = self.lock();
        let n = m.entry(ip).or_insert(0);
        if *n >= max {
            return None;
        }
        *n += 1;
        Some(PeerSlot(self.clone(), ip))
    }
}

impl Drop for PeerSlot {
    fn drop(&mut self) {
        let mut m = self.0.lock();
        if let Some(n) = m.get_mut(&self.1) {
            *n -= 1;
            if *n == 0 {
                m.remove(&self.1);
            }
        }
    }
}

/// Serves one connection with hyper.
async fn handle<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(
    stream: S,
    shared: Shared,
    stale: Duration,
    limits: Limits,
    _slot: PeerSlot,
) {
    let service = hyper::service::service_fn(move |req: Request<Incoming>| {
        let r = respond(&req, &shared, stale);
        async move { Ok::<_, Infallible>(r) }
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(limits.head_timeout)
        .keep_alive(false)
        // A client may shut its sending side once the request is out (`nc -N`): it still
        // gets the answer.
        .half_close(true)
        .title_case_headers(true)
        .max_buf_size(MAX_REQUEST)
        .serve_connection(TokioIo::new(stream), service);
    // Errors here are the client's (a malformed or slow request, a reset): hyper has already
    // answered what can be answered.
    if let Ok(Err(e)) = tokio::time::timeout(limits.connection_timeout, conn).await {
        tracing::debug!(error = %e, "HTTP connection ended with an error");
    }
}

/// Where a server's connections come from: a TCP listener, or a [`MemoryServer`]'s channel.
pub(crate) trait Acceptor: Send {
    /// A connection.
    type Stream: AsyncRead + AsyncWrite + Unpin + Send + 'static;
    /// The next connection and its peer's address.
    fn accept(
        &mut self,
    ) -> impl Future<Output = std::io::Result<(Self::Stream, SocketAddr)>> + Send;
}

impl Acceptor for TcpListener {
    type Stream = TcpStream;
    fn accept(&mut self) -> impl Future<Output = std::io::Result<(TcpStream, SocketAddr)>> + Send {
        TcpListener::accept(self)
    }
}

impl Acceptor for mpsc::Receiver<(DuplexStream, SocketAddr)> {
    type Stream = DuplexStream;
    async fn accept(&mut self) -> std::io::Result<(DuplexStream, SocketAddr)> {
        match self.recv().await {
            Some(c) => Ok(c),
            // No more connections: wait for shutdown.
            None => std::future::pending().await,
        }
    }
}

/// Accepts connections until shutdown.
pub(crate) async fn serve(listener: TcpListener, shared: Shared, stale: Duration) {
    serve_with(listener, shared, stale, Limits::default()).await;
}

/// [`serve`] with explicit limits, on any [`Acceptor`].
pub(crate) async fn serve_with<A: Acceptor>(
    mut listener: A,
    shared: Shared,
    stale: Duration,
    limits: Limits,
) {
    let mut conns = JoinSet::new();
    let peers = Arc::new(Peers::default());
    let mut refused_log = RateLimit::new(shared.refusal_log_every);
    let stop = Shared::stopped(shared.shutdown.clone());
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
            r = listener.accept() => match r {
                Ok((stream, peer)) => {
                    let slot = if conns.len() >= limits.max_connections {
                        Err("too many connections")
                    } else {
                        peers.take(peer.ip(), limits.max_per_peer).ok_or("too many connections from this address")
                    };
                    match slot {
                        Ok(slot) => {
                            conns.spawn(handle(stream, shared.clone(), stale, limits, slot));
                        }
                        Err(why) => {
                            shared.metrics.inc_http_refused();
                            note_refused(&mut refused_log, peer, why);
                        }
                    }
                }
                Err(e) => {
                    tracing::warn!(error = %e, "HTTP accept failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
    drop(listener);
    let drain = async { while conns.join_next().await.is_some() {} };
    if tokio::time::timeout(Duration::from_millis(500), drain)
        .await
        .is_err()
    {
        conns.abort_all();
    }
}

/// Buffer of each direction of a [`MemoryServer`] connection, bytes.
const MEMORY_BUFFER: usize = 64 * 1024;

/// The HTTP server of [`serve`] — routing, limits, per-peer caps, timeouts — on in-memory
/// connections instead of a socket. Runs on the current tokio runtime (with paused time, its
/// timeouts pass at once when nothing else can run).
pub struct MemoryServer {
    connect: mpsc::Sender<(DuplexStream, SocketAddr)>,
    stop: watch::Sender<bool>,
    task: JoinHandle<()>,
}

impl MemoryServer {
    /// Starts a server with `limits`; `/health` counts a heading older than 2 s as stale.
    /// Must be called inside a tokio runtime.
    pub fn start(metrics: Arc<Metrics>, health: Arc<Health>, limits: Limits) -> Self {
        let cfg = super::PublishConfig::default();
        let (stop, shutdown) = watch::channel(false);
        let shared = Shared::new(&cfg, metrics, health, shutdown);
        let (connect, accepted) = mpsc::channel(1);
        let task = tokio::spawn(serve_with(accepted, shared, cfg.stale_after, limits));
        Self {
            connect,
            stop,
            task,
        }
    }

    /// Opens a connection from `peer`; the server accepts it in order, or refuses it (the
    /// stream then reads its end at once).
    pub async fn connect(&self, peer: IpAddr) -> DuplexStream {
        let (client, server) = tokio::io::duplex(MEMORY_BUFFER);
        // A stopped server drops the stream: the client sees it closed.
        let _ = self
            .connect
            .send((server, SocketAddr::new(peer, 40000)))
            .await;
        client
    }

    /// Stops the server and waits for it.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
    }
}

fn note_refused(limit: &mut RateLimit, peer: SocketAddr, why: &str) {
    if let Some(suppressed) = limit.check() {
        tracing::warn!(%peer, reason = why, suppressed, "refusing HTTP connection");
    }
}
