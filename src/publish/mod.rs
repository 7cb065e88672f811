//! Publishers of headings on tokio: NMEA 0183 over UDP and TCP ([`nmea_out`]), gpsd's JSON
//! protocol over TCP ([`json_out`]), `/metrics`, `/health` and the live view's status page
//! over HTTP on hyper ([`http`], with the images of [`live`]); with the `ros2` feature,
//! `sensor_msgs/msg/Imu` and diagnostics on ROS 2 topics over DDS (`ros2`); with the
//! `foxglove` feature, the live view over the Foxglove WebSocket protocol (`foxglove`).
//!
//! [`start`] binds every configured listener and spawns the tasks; the returned [`Publisher`]
//! takes reports from any thread ([`Publisher::publish`] is a non-blocking broadcast send) and
//! stops everything with [`Publisher::shutdown`].
//!
//! Every TCP client has its own bounded view of the report stream (a `tokio::sync::broadcast`
//! receiver over a ring of [`PublishConfig::client_queue`] reports, from which a client that
//! falls behind skips to the newest) and its own bounded outgoing queue of
//! [`PublishConfig::client_queue`] messages, written by a task of its own. A client whose
//! queue stays full, or whose socket takes no bytes, for
//! [`PublishConfig::client_write_timeout_s`] does not read: it is dropped, logged and counted
//! (`skycompass_tcp_clients_dropped_total`). Accepted sockets get a small `SO_SNDBUF`
//! ([`PublishConfig::tcp_send_buffer`]) so that the kernel holds few seconds of a client that
//! does not read. No client can hold up another or the sender.

#[cfg(feature = "foxglove")]
pub mod foxglove;
mod health;
pub mod http;
pub mod json_out;
pub mod live;
pub mod nmea_out;
#[cfg(feature = "ros2")]
pub mod ros2;

pub use health::{Health, HealthReport, HealthStatus};

use crate::config::{PublishSection, MAX_AGE_S};
use crate::engine::HeadingSolution;
use crate::formats::nmea::ThsMode;
use crate::geometry::coordinates::Tilt;
use crate::service::metrics::{Metrics, Sink, SourceState};
use chrono::{DateTime, Utc};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpSocket, TcpStream};
use tokio::sync::{broadcast, watch};
use tokio::task::{JoinHandle, JoinSet};

/// One report, as the publishers see it: a frame's outcome, or a status report while no
/// frames arrive.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadingReport {
    /// Frame sequence number (for a status report, the frames processed so far).
    pub frame_index: u64,
    /// Capture time of the frame (for a status report, when it was made).
    pub capture_time: DateTime<Utc>,
    /// What the report says.
    pub outcome: Outcome,
    /// Capture to solution, seconds.
    pub latency_s: f64,
    /// The roll and pitch the frame was levelled with (None: solved level).
    pub tilt: Option<Tilt>,
}

/// What a report says.
// Nearly every report is a frame's, moved once into the `Arc` the publishers share: boxing the
// solution would cost an allocation per frame to shrink the rare status report.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The engine's answer for a frame.
    Frame(HeadingSolution),
    /// No frame has arrived for a while (the camera is lost or stalled): a report without a
    /// frame behind it, so that listeners hear of it (status invalid, THS mode `V`).
    NoFrame {
        /// Seconds since the last frame (or since start).
        seconds: f64,
        /// The source's state then (`lost`, `stalled`, `starting`).
        source_state: SourceState,
    },
}

impl HeadingReport {
    /// The engine's answer, when the report is about a frame.
    pub fn solution(&self) -> Option<&HeadingSolution> {
        match &self.outcome {
            Outcome::Frame(s) => Some(s),
            Outcome::NoFrame { .. } => None,
        }
    }

    /// A frame with a valid solution ([`HeadingSolution::is_valid`]).
    pub fn is_valid(&self) -> bool {
        self.solution().is_some_and(HeadingSolution::is_valid)
    }

    /// The heading when the report is valid.
    pub fn valid_heading(&self) -> Option<f64> {
        self.solution()
            .filter(|s| s.is_valid())
            .and_then(|s| s.heading_deg)
    }

    /// Why there is no valid heading, as published (`error` of ATT); None when there is none
    /// to tell.
    pub fn error(&self) -> Option<String> {
        match &self.outcome {
            Outcome::Frame(s) => s.error.as_ref().map(|e| e.to_string()),
            Outcome::NoFrame {
                seconds,
                source_state,
            } => Some(format!(
                "no frame for {seconds:.1} s (source {})",
                source_state.label()
            )),
        }
    }
}

/// Where to publish. Every address binds to localhost by default (the defaults of
/// `[publish]`, [`PublishSection`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PublishConfig {
    /// Targets of the THS/HDT datagrams.
    pub nmea_udp: Vec<SocketAddr>,
    /// NMEA TCP listener.
    pub nmea_tcp: Option<SocketAddr>,
    /// gpsd JSON protocol TCP listener.
    pub json_tcp: Option<SocketAddr>,
    /// HTTP listener for `/metrics` and `/health`.
    pub http: Option<SocketAddr>,
    /// A valid heading older than this no longer counts for `/health`.
    pub stale_after: Duration,
    /// Reports a TCP client may fall behind before it skips to the newest.
    pub client_queue: usize,
    /// A TCP client whose socket takes no bytes for this long is dropped, seconds.
    pub client_write_timeout_s: f64,
    /// Most clients per TCP listener; more are refused.
    pub max_clients: usize,
    /// `SO_SNDBUF` of accepted TCP clients, bytes (None: the system's default). Smaller
    /// buffers detect a client that does not read sooner.
    pub tcp_send_buffer: Option<u32>,
    /// Talker and THS mode of the NMEA sentences.
    pub nmea: nmea_out::NmeaStyle,
    /// `[publish.ros2]` (published only when `enabled`, in a build with the `ros2` feature).
    pub ros2: crate::config::Ros2Section,
    /// The Foxglove WebSocket listener (None: disabled).
    pub foxglove: Option<FoxgloveConfig>,
}

/// `[publish.foxglove]` as the publishers use it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FoxgloveConfig {
    /// Listener address.
    pub address: SocketAddr,
    /// Messages queued per client.
    pub message_backlog: usize,
}

impl PublishConfig {
    /// The publishers of `section` (checked by [`crate::config::Config::validate`]), with THS
    /// mode `mode`; the settings the file has no key for at their defaults. A staleness the
    /// check would refuse (not a positive number of seconds) is taken as the longest allowed.
    pub fn new(section: &PublishSection, mode: ThsMode) -> Self {
        let stale_after = Duration::try_from_secs_f64(section.stale_after_s)
            .ok()
            .filter(|d| !d.is_zero())
            .unwrap_or(Duration::from_secs_f64(MAX_AGE_S));
        Self {
            nmea_udp: section.nmea_udp.clone(),
            nmea_tcp: section.nmea_tcp,
            json_tcp: section.json_tcp,
            http: section.http,
            stale_after,
            client_queue: 64,
            client_write_timeout_s: 5.0,
            max_clients: 32,
            tcp_send_buffer: Some(16 * 1024),
            nmea: nmea_out::NmeaStyle {
                talker: section.nmea_talker,
                mode,
            },
            ros2: section.ros2.clone(),
            foxglove: section.foxglove.enabled.then_some(FoxgloveConfig {
                address: section.foxglove.address,
                message_backlog: section.foxglove.message_backlog,
            }),
        }
    }
}

impl Default for PublishConfig {
    /// The defaults of `[publish]`, with the THS mode of live data.
    fn default() -> Self {
        Self::new(
            &PublishSection::default(),
            nmea_out::NmeaStyle::default().mode,
        )
    }
}

/// Errors of starting the publishers.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// A socket could not be bound.
    #[error("{what} {addr}: {reason}")]
    Bind {
        /// Which socket ("NMEA TCP listener", …).
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// Short reason ("address in use", …).
        reason: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The configuration is unusable.
    #[error("publish configuration: {0}")]
    Config(String),
}

impl PublishError {
    /// A bind error with a short reason for the common cases.
    pub fn bind(what: &'static str, addr: SocketAddr, source: std::io::Error) -> Self {
        use std::io::ErrorKind as K;
        let reason = match source.kind() {
            K::AddrInUse => "address in use".to_string(),
            K::AddrNotAvailable => "address not available on this host".to_string(),
            K::PermissionDenied => "permission denied".to_string(),
            _ => source.to_string(),
        };
        Self::Bind {
            what,
            addr,
            reason,
            source,
        }
    }
}

/// The addresses the publishers actually use (ports resolved when configured as 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BoundAddrs {
    /// Local address of the IPv4 socket sending NMEA datagrams.
    pub nmea_udp_v4: Option<SocketAddr>,
    /// Local address of the IPv6 socket sending NMEA datagrams.
    pub nmea_udp_v6: Option<SocketAddr>,
    /// NMEA TCP listener.
    pub nmea_tcp: Option<SocketAddr>,
    /// JSON TCP listener.
    pub json_tcp: Option<SocketAddr>,
    /// HTTP listener.
    pub http: Option<SocketAddr>,
    /// Foxglove WebSocket listener.
    pub foxglove: Option<SocketAddr>,
}

/// Shared by all publisher tasks.
#[derive(Debug, Clone)]
pub(crate) struct Shared {
    pub(crate) metrics: Arc<Metrics>,
    pub(crate) health: Arc<Health>,
    pub(crate) shutdown: watch::Receiver<bool>,
    pub(crate) write_timeout: Duration,
    pub(crate) max_clients: usize,
    /// Capacity of each TCP client's outgoing queue, messages.
    pub(crate) client_queue: usize,
    /// The newest report (for `?POLL`).
    pub(crate) latest: Arc<Mutex<Option<Arc<HeadingReport>>>>,
    /// When the publishers started (the device's `activated` time).
    pub(crate) started: DateTime<Utc>,
    /// Least time between two warnings about refused connections ([`REFUSAL_LOG_EVERY`]).
    pub(crate) refusal_log_every: Duration,
    /// The live view (None: the status page and its images are not served).
    pub(crate) live: Option<Arc<live::LiveState>>,
}

impl Shared {
    /// The state of publishers configured by `cfg` (its durations already checked), which
    /// stop when `shutdown` turns true.
    pub(crate) fn new(
        cfg: &PublishConfig,
        metrics: Arc<Metrics>,
        health: Arc<Health>,
        shutdown: watch::Receiver<bool>,
    ) -> Self {
        Self {
            metrics,
            health,
            shutdown,
            write_timeout: Duration::from_secs_f64(cfg.client_write_timeout_s),
            max_clients: cfg.max_clients.max(1),
            client_queue: cfg.client_queue.max(1),
            latest: Arc::new(Mutex::new(None)),
            started: Utc::now(),
            refusal_log_every: REFUSAL_LOG_EVERY,
            live: None,
        }
    }

    /// Resolves when shutdown is requested (or the publisher is gone).
    pub(crate) async fn stopped(mut rx: watch::Receiver<bool>) {
        while !*rx.borrow_and_update() {
            if rx.changed().await.is_err() {
                return;
            }
        }
    }
}

/// Running publishers. Dropping it without [`Publisher::shutdown`] also stops the tasks (they
/// see the stop channel close) but does not wait for them.
#[derive(Debug)]
pub struct Publisher {
    tx: broadcast::Sender<Arc<HeadingReport>>,
    addrs: BoundAddrs,
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
    metrics: Arc<Metrics>,
    health: Arc<Health>,
    latest: Arc<Mutex<Option<Arc<HeadingReport>>>>,
    live: Option<Arc<live::LiveState>>,
}

/// At most one warning about refused connections per listener in this time; the next one
/// says how many were held back.
pub const REFUSAL_LOG_EVERY: Duration = Duration::from_secs(10);

/// How long [`Publisher::shutdown`] waits for the tasks before aborting them.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// Binds every configured socket and starts the publishers. Must be called inside a tokio
/// runtime. Errors name the socket, the address and the reason.
pub async fn start(
    cfg: PublishConfig,
    metrics: Arc<Metrics>,
    health: Arc<Health>,
) -> Result<Publisher, PublishError> {
    start_with_live(cfg, metrics, health, None).await
}

/// [`start`], with the live view's status page and images served on the HTTP listener from
/// `live` (and the heading history noted there).
pub async fn start_with_live(
    cfg: PublishConfig,
    metrics: Arc<Metrics>,
    health: Arc<Health>,
    live: Option<Arc<live::LiveState>>,
) -> Result<Publisher, PublishError> {
    if !(cfg.client_write_timeout_s.is_finite() && cfg.client_write_timeout_s > 0.0) {
        return Err(PublishError::Config(format!(
            "client_write_timeout_s = {} is not a positive number of seconds",
            cfg.client_write_timeout_s
        )));
    }
    let (tx, _) = broadcast::channel(cfg.client_queue.max(1));
    let (stop, stop_rx) = watch::channel(false);
    let mut shared = Shared::new(&cfg, metrics.clone(), health.clone(), stop_rx);
    shared.live = live.clone();
    let mut addrs = BoundAddrs::default();

    // Bind everything first so that a failure leaves nothing running.
    let udp = nmea_out::UdpPublisher::bind(&cfg.nmea_udp).await?;
    (addrs.nmea_udp_v4, addrs.nmea_udp_v6) = udp.local_addrs();
    let nmea_tcp = match cfg.nmea_tcp {
        Some(a) => Some(bind_tcp("NMEA TCP listener", a, cfg.tcp_send_buffer)?),
        None => None,
    };
    let json_tcp = match cfg.json_tcp {
        Some(a) => Some(bind_tcp("JSON TCP listener", a, cfg.tcp_send_buffer)?),
        None => None,
    };
    let http = match cfg.http {
        Some(a) => Some(bind_tcp("HTTP listener", a, None)?),
        None => None,
    };
    #[cfg(feature = "ros2")]
    let ros2 = match cfg.ros2.enabled {
        true => Some(ros2::Ros2Publisher::create(&cfg.ros2)?),
        false => None,
    };
    #[cfg(feature = "foxglove")]
    let foxglove = match &cfg.foxglove {
        Some(f) => Some(foxglove::FoxgloveServer::start(f).await?),
        None => None,
    };
    #[cfg(not(feature = "foxglove"))]
    if let Some(f) = &cfg.foxglove {
        return Err(PublishError::Config(format!(
            "the Foxglove listener {} needs a build with the cargo feature foxglove",
            f.address
        )));
    }

    let mut tasks = Vec::new();
    if udp.has_targets() {
        tasks.push(tokio::spawn(udp.run(
            tx.subscribe(),
            shared.clone(),
            cfg.nmea,
        )));
    }
    if let Some((l, a)) = nmea_tcp {
        addrs.nmea_tcp = Some(a);
        tasks.push(tokio::spawn(nmea_out::serve_tcp(
            l,
            tx.clone(),
            shared.clone(),
            cfg.nmea,
        )));
    }
    if let Some((l, a)) = json_tcp {
        addrs.json_tcp = Some(a);
        tasks.push(tokio::spawn(json_out::serve_tcp(
            l,
            tx.clone(),
            shared.clone(),
        )));
    }
    if let Some((l, a)) = http {
        addrs.http = Some(a);
        tasks.push(tokio::spawn(http::serve(
            l,
            shared.clone(),
            cfg.stale_after,
        )));
    }
    #[cfg(feature = "ros2")]
    if let Some(node) = ros2 {
        tracing::info!(node = %node.node_name(), domain_id = cfg.ros2.domain_id,
            imu = %cfg.ros2.resolve(&cfg.ros2.imu_topic),
            diagnostics = %cfg.ros2.resolve(&cfg.ros2.diagnostics_topic), "ROS 2 node started");
        tasks.push(tokio::spawn(node.run(tx.subscribe(), shared.clone())));
    }
    #[cfg(feature = "foxglove")]
    if let Some((server, a)) = foxglove {
        addrs.foxglove = Some(a);
        tasks.push(tokio::spawn(foxglove::run(
            server,
            tx.subscribe(),
            shared.clone(),
            live.clone(),
        )));
    }
    tracing::info!(
        nmea_udp = %list(&cfg.nmea_udp),
        nmea_tcp = %show(addrs.nmea_tcp),
        json_tcp = %show(addrs.json_tcp),
        http = %show(addrs.http),
        foxglove = %show(addrs.foxglove),
        "publishers started"
    );
    Ok(Publisher {
        tx,
        addrs,
        stop,
        tasks,
        metrics,
        health,
        latest: shared.latest.clone(),
        live,
    })
}

/// An address as text, "" for none.
pub fn show(a: Option<SocketAddr>) -> String {
    a.map(|a| a.to_string()).unwrap_or_default()
}

/// Addresses as a comma-separated list.
pub fn list(a: &[SocketAddr]) -> String {
    a.iter()
        .map(|a| a.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// Binds a TCP listener (`SO_REUSEADDR`, and `SO_SNDBUF`, inherited by accepted sockets, when
/// given).
fn bind_tcp(
    what: &'static str,
    addr: SocketAddr,
    send_buffer: Option<u32>,
) -> Result<(TcpListener, SocketAddr), PublishError> {
    let err = |e| PublishError::bind(what, addr, e);
    let socket = if addr.is_ipv4() {
        TcpSocket::new_v4()
    } else {
        TcpSocket::new_v6()
    }
    .map_err(err)?;
    socket.set_reuseaddr(true).map_err(err)?;
    if let Some(n) = send_buffer {
        socket.set_send_buffer_size(n).map_err(err)?;
    }
    socket.bind(addr).map_err(err)?;
    let listener = socket.listen(128).map_err(err)?;
    let local = listener.local_addr().map_err(err)?;
    Ok((listener, local))
}

/// Longest line a TCP client may send us; a longer one closes the connection.
pub const MAX_CLIENT_LINE: usize = 4096;

/// What one TCP client is sent: a greeting, the reports, and answers to its commands.
pub(crate) trait ClientSession: Send {
    /// Sent once on connect.
    fn greeting(&mut self) -> Option<String>;
    /// The bytes of one report for this client, if it wants it.
    fn report(&mut self, r: &HeadingReport) -> Option<String>;
    /// The answer to one command (a `;`- or newline-terminated piece of client input).
    fn command(&mut self, cmd: &str, shared: &Shared) -> Vec<String>;
    /// Whether reports are sent to this client as they come. One that closes its sending
    /// side while this is false can never be sent anything again, so it is closed.
    fn streams(&self) -> bool;
}

/// Makes a new client's session.
pub(crate) type NewSession = Arc<dyn Fn() -> Box<dyn ClientSession> + Send + Sync>;

/// How one kind of TCP client is served.
#[derive(Clone)]
pub(crate) struct ClientKind {
    /// Which sink, for metrics and logs.
    pub(crate) sink: Sink,
    /// A new client's session.
    pub(crate) session: NewSession,
}

/// Decrements `tcp_clients` however a client task ends (also when aborted).
struct ClientGuard(Arc<Metrics>);

impl Drop for ClientGuard {
    fn drop(&mut self) {
        self.0.dec_tcp_clients();
    }
}

/// Accepts clients until shutdown and serves each in its own task; on shutdown waits a little
/// for the clients to close gracefully, then aborts the rest. Refusals (the listener full) are
/// counted and logged at most once per [`Shared::refusal_log_every`].
pub(crate) async fn serve_clients(
    listener: TcpListener,
    tx: broadcast::Sender<Arc<HeadingReport>>,
    shared: Shared,
    kind: ClientKind,
) {
    let name = kind.sink.label();
    let mut clients = JoinSet::new();
    let mut refused_log = nmea_out::RateLimit::new(shared.refusal_log_every);
    let stop = Shared::stopped(shared.shutdown.clone());
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            Some(_) = clients.join_next(), if !clients.is_empty() => {}
            r = listener.accept() => match r {
                Ok((stream, peer)) => {
                    if clients.len() >= shared.max_clients {
                        shared.metrics.inc_tcp_clients_refused(kind.sink);
                        if let Some(suppressed) = refused_log.check() {
                            tracing::warn!(sink = name, %peer, max = shared.max_clients, suppressed,
                                "refusing TCP client: too many clients");
                        }
                        continue;
                    }
                    let _ = stream.set_nodelay(true);
                    shared.metrics.inc_tcp_clients();
                    tracing::info!(sink = name, %peer, "TCP client connected");
                    let guard = ClientGuard(shared.metrics.clone());
                    clients.spawn(serve_client(stream, peer, tx.subscribe(), shared.clone(), kind.clone(), guard));
                }
                Err(e) => {
                    // Out of descriptors and the like: back off instead of spinning.
                    tracing::warn!(sink = name, error = %e, "TCP accept failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
    drop(listener);
    let drain = async { while clients.join_next().await.is_some() {} };
    if tokio::time::timeout(SHUTDOWN_GRACE / 2, drain)
        .await
        .is_err()
    {
        tracing::warn!(
            sink = name,
            left = clients.len(),
            "TCP clients did not close in time"
        );
        clients.abort_all();
    }
}

/// Why a client connection ended.
enum ClientEnd {
    Shutdown,
    Gone(String),
    /// It does not take what it is sent.
    Lagging(String),
    /// It broke the protocol.
    Dropped(String),
}

impl std::fmt::Display for ClientEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClientEnd::Shutdown => f.write_str("shutdown"),
            ClientEnd::Gone(why) | ClientEnd::Lagging(why) | ClientEnd::Dropped(why) => {
                f.write_str(why)
            }
        }
    }
}

/// Writes what the client's queue holds, each write within `wt`; ends when the queue closes
/// (then shuts the socket down) or the client stops taking data.
async fn write_queue(
    mut wr: tokio::net::tcp::OwnedWriteHalf,
    mut queue: tokio::sync::mpsc::Receiver<String>,
    wt: Duration,
) -> ClientEnd {
    while let Some(text) = queue.recv().await {
        match tokio::time::timeout(wt, wr.write_all(text.as_bytes())).await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return ClientEnd::Gone(format!("write failed: {e}")),
            Err(_) => {
                return ClientEnd::Lagging(format!(
                    "socket took no data for {:.1} s",
                    wt.as_secs_f64()
                ))
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_millis(500), wr.shutdown()).await;
    ClientEnd::Shutdown
}

/// The sending side of a client's bounded outgoing queue.
struct Outgoing {
    tx: tokio::sync::mpsc::Sender<String>,
    full_since: Option<Instant>,
    drop_after: Duration,
}

impl Outgoing {
    /// Queues `text`; a queue that stays full for `drop_after` drops the client. A closed
    /// queue (the writer ended) is left to the writer's own reason.
    fn offer(&mut self, text: String) -> Result<(), ClientEnd> {
        use tokio::sync::mpsc::error::TrySendError;
        match self.tx.try_send(text) {
            Ok(()) => {
                self.full_since = None;
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                let since = *self.full_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= self.drop_after {
                    Err(ClientEnd::Lagging(format!(
                        "outgoing queue full for {:.1} s",
                        since.elapsed().as_secs_f64()
                    )))
                } else {
                    Ok(())
                }
            }
            Err(TrySendError::Closed(_)) => Ok(()),
        }
    }
}

/// Splits client input into commands at `;` and line ends; `pending` keeps an unfinished one.
/// Err when a command grows beyond [`MAX_CLIENT_LINE`].
fn split_commands(pending: &mut Vec<u8>, input: &[u8]) -> Result<Vec<String>, ClientEnd> {
    let mut out = Vec::new();
    for &b in input {
        if matches!(b, b';' | b'\n' | b'\r') {
            let cmd = String::from_utf8_lossy(pending).trim().to_string();
            pending.clear();
            if !cmd.is_empty() {
                out.push(cmd);
            }
        } else {
            pending.push(b);
            if pending.len() > MAX_CLIENT_LINE {
                return Err(ClientEnd::Dropped(format!(
                    "sent a line longer than {MAX_CLIENT_LINE} bytes"
                )));
            }
        }
    }
    Ok(out)
}

async fn serve_client(
    stream: TcpStream,
    peer: SocketAddr,
    mut rx: broadcast::Receiver<Arc<HeadingReport>>,
    shared: Shared,
    kind: ClientKind,
    _guard: ClientGuard,
) {
    let name = kind.sink.label();
    let (mut rd, wr) = stream.into_split();
    let (qtx, qrx) = tokio::sync::mpsc::channel(shared.client_queue);
    let mut writer = tokio::spawn(write_queue(wr, qrx, shared.write_timeout));
    let mut out = Outgoing {
        tx: qtx,
        full_since: None,
        drop_after: shared.write_timeout,
    };
    let mut session = (kind.session)();
    let stop = Shared::stopped(shared.shutdown.clone());
    tokio::pin!(stop);
    let mut buf = [0u8; 1024];
    let mut pending = Vec::new();
    let mut reading = true;
    let mut end = session.greeting().and_then(|g| out.offer(g).err());
    let mut writer_end = None;
    while end.is_none() {
        tokio::select! {
            _ = &mut stop => end = Some(ClientEnd::Shutdown),
            w = &mut writer => {
                let why = w.unwrap_or_else(|e| ClientEnd::Gone(format!("writer failed: {e}")));
                writer_end = Some(());
                end = Some(why);
            }
            r = rx.recv() => match r {
                Ok(report) => {
                    if let Some(text) = session.report(&report) {
                        end = out.offer(text).err();
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::debug!(sink = name, %peer, skipped = n, "TCP client behind; skipped to newer reports");
                }
                Err(broadcast::error::RecvError::Closed) => end = Some(ClientEnd::Shutdown),
            },
            r = rd.read(&mut buf), if reading => match r {
                // Half-closed: a client that is sent reports may still read them. One that
                // is not (a gpsd client that never asked to watch) is closed, after what it
                // was answered: else a client gone without a word would hold its slot and
                // its socket (in CLOSE-WAIT) for ever, since nothing is ever written to it.
                Ok(0) if session.streams() => reading = false,
                Ok(0) => end = Some(ClientEnd::Shutdown),
                Ok(n) => match split_commands(&mut pending, &buf[..n]) {
                    Ok(cmds) => {
                        for cmd in cmds {
                            for text in session.command(&cmd, &shared) {
                                if end.is_none() {
                                    end = out.offer(text).err();
                                }
                            }
                        }
                    }
                    Err(e) => end = Some(e),
                },
                Err(e) => end = Some(ClientEnd::Gone(format!("read failed: {e}"))),
            },
        }
    }
    // Close the queue: the writer sends what is queued and shuts the socket down (shutdown),
    // or is stopped (a client that is gone or dropped).
    drop(out);
    if writer_end.is_none() {
        if matches!(end, Some(ClientEnd::Shutdown)) {
            let _ = tokio::time::timeout(Duration::from_secs(1), &mut writer).await;
        }
        writer.abort();
    }
    match end {
        Some(ClientEnd::Shutdown) | None => {
            tracing::debug!(sink = name, %peer, "TCP client closed");
        }
        Some(ClientEnd::Gone(why)) => {
            tracing::info!(sink = name, %peer, reason = %why, "TCP client disconnected");
        }
        Some(ClientEnd::Lagging(why)) => {
            shared.metrics.inc_publish_errors(kind.sink);
            shared.metrics.inc_tcp_clients_dropped(kind.sink);
            tracing::warn!(sink = name, %peer, reason = %why, "dropping TCP client: it does not read");
        }
        Some(ClientEnd::Dropped(why)) => {
            shared.metrics.inc_publish_errors(kind.sink);
            tracing::warn!(sink = name, %peer, reason = %why, "dropping TCP client");
        }
    }
}

impl Publisher {
    /// A sender for reports; sending never blocks and works from any thread. Reports sent
    /// this way bypass the health and latency bookkeeping of [`Publisher::publish`].
    pub fn sender(&self) -> broadcast::Sender<Arc<HeadingReport>> {
        self.tx.clone()
    }

    /// Publishes a report: notes it in [`Health`], records the capture-to-publish latency and
    /// hands it to every publisher. Never blocks; callable from any thread.
    pub fn publish(&self, report: HeadingReport) {
        self.health.note_report(&report);
        if let Some(l) = &self.live {
            l.note_report(&report);
        }
        // From the frame's arrival on this host: a replayed frame's capture time lies in the
        // past by as long as the recording is old.
        self.metrics.observe_stage(
            crate::service::metrics::Stage::CaptureToPublish,
            report.latency_s,
        );
        let report = Arc::new(report);
        *self.latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(report.clone());
        // No receiver (nothing configured, or no client yet) is not an error.
        let _ = self.tx.send(report);
    }

    /// The bound addresses.
    pub fn local_addrs(&self) -> BoundAddrs {
        self.addrs
    }

    /// Stops the listeners and closes client connections (flushing what they were sent),
    /// waiting at most [`SHUTDOWN_GRACE`] before aborting what is left.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let deadline = tokio::time::Instant::now() + SHUTDOWN_GRACE;
        for mut t in self.tasks {
            if tokio::time::timeout_at(deadline, &mut t).await.is_err() {
                tracing::warn!("publisher task did not stop in time; aborting it");
                t.abort();
            }
        }
        tracing::info!("publishers stopped");
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
pub(crate) mod testutil {
    //! Reports for the tests.
    use super::{HeadingReport, Outcome};
    use crate::engine::{HeadingSolution, SolveFailure, SolveMode};

    /// A valid report with `heading` or an invalid one (too few units) when None.
    pub fn report(index: u64, heading: Option<f64>) -> HeadingReport {
        let valid = heading.is_some();
        let solution = HeadingSolution {
            heading_deg: heading,
            heading_alt_deg: heading.map(|h| (h + 180.0) % 360.0),
            ambiguity_resolved: valid,
            ambiguity_margin: 0.1,
            heading_std_deg: valid.then_some(0.25),
            sun_bearing_deg: valid.then_some(40.0),
            sun_bearing_alt_deg: valid.then_some(220.0),
            sun_elevation_deg: valid.then_some(35.5),
            sun_elevation_std_deg: valid.then_some(0.5),
            sun_azimuth_deg: valid.then_some(150.0),
            sun_elevation_expected_deg: valid.then_some(35.0),
            a: None,
            k1: None,
            k2: None,
            residual_chi2: None,
            residual_rms_deg: valid.then_some(1.5),
            similarity: valid.then_some(0.97),
            units_used: if valid { 5000 } else { 12 },
            units_rejected: 100,
            rejected: Default::default(),
            usable_sky_fraction: if valid { 0.98 } else { 0.1 },
            mode: valid.then_some(SolveMode::Tracking),
            iterations: 3,
            error: (!valid).then(|| SolveFailure::TooFewUnits {
                used: 12,
                required: 200,
                cause: "88 units too dark".into(),
            }),
            sun_disc: crate::engine::SunDiscReport::not_looked_for(),
        };
        HeadingReport {
            frame_index: index,
            capture_time: chrono::DateTime::from_timestamp_millis(
                1_782_000_000_000 + index as i64 * 100,
            )
            .unwrap_or_default(),
            outcome: Outcome::Frame(solution),
            latency_s: 0.05,
            tilt: None,
        }
    }

    /// A configuration with every listener on 127.0.0.1:0 and no UDP target.
    pub fn local_config() -> super::PublishConfig {
        let any = Some(std::net::SocketAddr::from(([127, 0, 0, 1], 0)));
        super::PublishConfig {
            nmea_udp: vec![],
            nmea_tcp: any,
            json_tcp: any,
            http: any,
            ..Default::default()
        }
    }
}
