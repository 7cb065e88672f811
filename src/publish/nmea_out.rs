//! NMEA 0183 out: `THS` for every report and `HDT` after it when the report is valid, from the
//! configured talker ([`NmeaStyle`]).
//!
//! UDP: one datagram per sentence (THS first), to every configured target, from one socket
//! per address family. TCP: every client gets the same sentences as one write per report.

use super::{ClientKind, ClientSession, HeadingReport, PublishError, Shared};
use crate::formats::nmea;
use crate::service::metrics::{Metrics, Sink, Stage};
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::broadcast;

/// How the sentences are written: the talker and the THS mode of a valid heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NmeaStyle {
    /// The talker (`IN` by default).
    pub talker: nmea::Talker,
    /// `A` for live data, `S` for simulated or replayed data.
    pub mode: nmea::ThsMode,
}

/// The sentences of one report, in order: THS (the style's mode, or `V`), then HDT when valid.
pub fn sentences(r: &HeadingReport, style: NmeaStyle) -> Vec<String> {
    let valid = r.is_valid();
    let mut out = vec![nmea::ths(
        style.talker,
        r.valid_heading(),
        valid,
        style.mode,
    )];
    if let Some(h) = r.valid_heading() {
        out.push(nmea::hdt(style.talker, h));
    }
    out
}

/// The sentences of one report as one string (what a TCP client receives).
pub fn render_tcp(r: &HeadingReport, style: NmeaStyle) -> String {
    sentences(r, style).concat()
}

/// An NMEA TCP client: every report, client input ignored.
struct NmeaSession(NmeaStyle);

impl ClientSession for NmeaSession {
    fn greeting(&mut self) -> Option<String> {
        None
    }
    fn report(&mut self, r: &HeadingReport) -> Option<String> {
        Some(render_tcp(r, self.0))
    }
    fn command(&mut self, _cmd: &str, _shared: &Shared) -> Vec<String> {
        Vec::new()
    }
    fn streams(&self) -> bool {
        true
    }
}

/// Emits at most one warning per interval, counting what it held back.
#[derive(Debug)]
pub(crate) struct RateLimit {
    every: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimit {
    /// At most one per `every`.
    pub(crate) fn new(every: Duration) -> Self {
        Self {
            every,
            last: None,
            suppressed: 0,
        }
    }

    /// Some(number suppressed since the last one) when a warning may be logged now.
    pub(crate) fn check(&mut self) -> Option<u64> {
        self.check_at(Instant::now())
    }

    /// [`RateLimit::check`] at `now`.
    pub(crate) fn check_at(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(t) if now.duration_since(t) < self.every => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

/// The UDP sender: sockets bound and targets known.
#[derive(Debug)]
pub(crate) struct UdpPublisher {
    v4: Option<(UdpSocket, Vec<SocketAddr>)>,
    v6: Option<(UdpSocket, Vec<SocketAddr>)>,
}

impl UdpPublisher {
    /// Binds one socket per address family in use: on loopback when every target of that
    /// family is a loopback address, else on the unspecified address (broadcast allowed).
    pub(crate) async fn bind(targets: &[SocketAddr]) -> Result<Self, PublishError> {
        let (t4, t6): (Vec<SocketAddr>, Vec<SocketAddr>) =
            targets.iter().partition(|a| a.is_ipv4());
        let bind = |local: SocketAddr, broadcast: bool| async move {
            let what = "NMEA UDP socket";
            let s = UdpSocket::bind(local)
                .await
                .map_err(|e| PublishError::bind(what, local, e))?;
            if broadcast {
                s.set_broadcast(true)
                    .map_err(|e| PublishError::bind(what, local, e))?;
            }
            Ok::<_, PublishError>(s)
        };
        let mut out = Self { v4: None, v6: None };
        if !t4.is_empty() {
            let lo = t4.iter().all(|a| a.ip().is_loopback());
            let ip = if lo {
                Ipv4Addr::LOCALHOST
            } else {
                Ipv4Addr::UNSPECIFIED
            };
            out.v4 = Some((bind(SocketAddr::from((ip, 0)), !lo).await?, t4));
        }
        if !t6.is_empty() {
            let lo = t6.iter().all(|a| a.ip().is_loopback());
            let ip = if lo {
                Ipv6Addr::LOCALHOST
            } else {
                Ipv6Addr::UNSPECIFIED
            };
            out.v6 = Some((bind(SocketAddr::from((ip, 0)), false).await?, t6));
        }
        Ok(out)
    }

    /// Whether there is anything to send to.
    pub(crate) fn has_targets(&self) -> bool {
        self.v4.is_some() || self.v6.is_some()
    }

    /// Local addresses of the IPv4 and IPv6 sockets.
    pub(crate) fn local_addrs(&self) -> (Option<SocketAddr>, Option<SocketAddr>) {
        let a = |s: &Option<(UdpSocket, Vec<SocketAddr>)>| {
            s.as_ref().and_then(|(s, _)| s.local_addr().ok())
        };
        (a(&self.v4), a(&self.v6))
    }

    /// Sends every report until shutdown. Send errors are counted and logged (at most one
    /// warning per 10 s); they never stop the sender.
    pub(crate) async fn run(
        self,
        mut rx: broadcast::Receiver<Arc<HeadingReport>>,
        shared: Shared,
        style: NmeaStyle,
    ) {
        let stop = Shared::stopped(shared.shutdown.clone());
        tokio::pin!(stop);
        let mut limit = RateLimit::new(Duration::from_secs(10));
        loop {
            let report = tokio::select! {
                _ = &mut stop => break,
                r = rx.recv() => match r {
                    Ok(r) => r,
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::debug!(skipped = n, "UDP publisher behind; skipped to newer reports");
                        continue;
                    }
                    Err(broadcast::error::RecvError::Closed) => break,
                },
            };
            let t0 = Instant::now();
            let lines = sentences(&report, style);
            for (socket, targets) in [&self.v4, &self.v6].into_iter().flatten() {
                for target in targets {
                    for line in &lines {
                        if let Err(e) = socket.send_to(line.as_bytes(), target).await {
                            note_udp_error(&shared.metrics, &mut limit, *target, &e);
                        }
                    }
                }
            }
            shared
                .metrics
                .observe_stage(Stage::Publish, t0.elapsed().as_secs_f64());
        }
    }
}

fn note_udp_error(
    metrics: &Metrics,
    limit: &mut RateLimit,
    target: SocketAddr,
    e: &std::io::Error,
) {
    metrics.inc_publish_errors(Sink::Udp);
    if let Some(suppressed) = limit.check() {
        tracing::warn!(%target, error = %e, suppressed, "NMEA UDP send failed");
    }
}

/// Serves NMEA TCP clients until shutdown.
pub(crate) async fn serve_tcp(
    listener: TcpListener,
    tx: broadcast::Sender<Arc<HeadingReport>>,
    shared: Shared,
    style: NmeaStyle,
) {
    let kind = ClientKind {
        sink: Sink::TcpNmea,
        session: Arc::new(move || Box::new(NmeaSession(style))),
    };
    super::serve_clients(listener, tx, shared, kind).await;
}
