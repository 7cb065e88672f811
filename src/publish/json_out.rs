//! gpsd's JSON protocol (`gpsd_json(5)`, protocol 3.14 as gpsd 3.22 speaks it) over TCP: a
//! `VERSION` object on connect and nothing more until the client sends
//! `?WATCH={"enable":true,"json":true};`, answered with `DEVICES` and `WATCH`; then one `ATT`
//! object per report until `?WATCH={"enable":false};`. `?POLL;` is answered with a `POLL`
//! object (with the newest ATT in `att`), `?DEVICES;` with `DEVICES`, `?VERSION;` with
//! `VERSION`, anything else with an `ERROR` object. Commands end at `;` or a line end; every
//! object ends in CRLF, as gpsd's do.

use super::{ClientKind, ClientSession, HeadingReport, Shared};
use crate::engine::SolveMode;
use crate::service::metrics::Sink;
use chrono::SecondsFormat;
use serde::Serialize;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio::sync::broadcast;

/// gpsd protocol version announced in `VERSION`.
pub const PROTO_MAJOR: u32 = 3;
/// gpsd protocol minor version announced in `VERSION`.
pub const PROTO_MINOR: u32 = 14;
/// The device path in `DEVICES` and `ATT`.
pub const DEVICE: &str = "skycompass";

/// The gpsd `VERSION` object.
#[derive(Debug, Serialize)]
pub struct Version {
    /// Always `VERSION`.
    pub class: &'static str,
    /// This crate's version.
    pub release: &'static str,
    /// The same.
    pub rev: &'static str,
    /// [`PROTO_MAJOR`].
    pub proto_major: u32,
    /// [`PROTO_MINOR`].
    pub proto_minor: u32,
}

/// The `ATT` object of one report. gpsd's fields come first, in gpsd's order and with gpsd's
/// names (`class`, `device`, `heading`, `time`; `heading` left out unless valid, as gpsd leaves
/// out what it does not know), so that libgps, which stops reading an object at the first key
/// it does not know, has them all; the rest are ours.
#[derive(Debug, Serialize)]
pub struct Att {
    /// Always `ATT`.
    pub class: &'static str,
    /// Always [`DEVICE`].
    pub device: &'static str,
    /// True heading, degrees; absent unless valid.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heading: Option<f64>,
    /// Capture time, RFC 3339 with milliseconds, `Z`.
    pub time: String,
    /// 1-σ heading uncertainty, degrees.
    pub heading_std: Option<f64>,
    /// The half-turn alternative heading, degrees.
    pub heading_alt: Option<f64>,
    /// `valid` or `invalid`.
    pub status: &'static str,
    /// `cold`, `tracking` or null.
    pub mode: Option<SolveMode>,
    /// Whether the half-turn choice had a safe margin.
    pub ambiguity_resolved: bool,
    /// Sun bearing clockwise from forward, degrees.
    pub sun_bearing: Option<f64>,
    /// Fitted sun elevation, degrees.
    pub sun_elevation: Option<f64>,
    /// Sun azimuth used for the heading, degrees.
    pub sun_azimuth: Option<f64>,
    /// RMS AOP residual, degrees.
    pub residual_rms: Option<f64>,
    /// Fraction of units within 10° of the model.
    pub similarity: Option<f64>,
    /// Units in the fit.
    pub units_used: usize,
    /// Share of the FOV's units that entered the fit (clouds, obstructions and the static
    /// mask take the rest); null in a status report without a frame.
    pub usable_sky_fraction: Option<f64>,
    /// Why there is no heading.
    pub error: Option<String>,
    /// Frame sequence number.
    pub frame: u64,
    /// Capture to solution, seconds.
    pub latency: f64,
    /// The sun disc (`status` used, not_visible, rejected or disabled, `reason`, and what it
    /// measured); null for a status report without a frame.
    pub sun_disc: Option<crate::engine::SunDiscReport>,
}

impl Att {
    /// The ATT object of a report.
    pub fn of(r: &HeadingReport) -> Self {
        // A status report without a frame has none of the solution's fields.
        let s = r.solution();
        let field = |f: fn(&crate::engine::HeadingSolution) -> Option<f64>| s.and_then(f);
        Self {
            class: "ATT",
            device: DEVICE,
            heading: r.valid_heading(),
            time: r.capture_time.to_rfc3339_opts(SecondsFormat::Millis, true),
            heading_std: field(|s| s.heading_std_deg),
            heading_alt: field(|s| s.heading_alt_deg),
            status: if r.is_valid() { "valid" } else { "invalid" },
            mode: s.and_then(|s| s.mode),
            ambiguity_resolved: s.is_some_and(|s| s.ambiguity_resolved),
            sun_bearing: field(|s| s.sun_bearing_deg),
            sun_elevation: field(|s| s.sun_elevation_deg),
            sun_azimuth: field(|s| s.sun_azimuth_deg),
            residual_rms: field(|s| s.residual_rms_deg),
            similarity: field(|s| s.similarity),
            units_used: s.map_or(0, |s| s.units_used),
            usable_sky_fraction: s.map(|s| s.usable_sky_fraction),
            error: r.error(),
            frame: r.frame_index,
            latency: r.latency_s,
            sun_disc: s.map(|s| s.sun_disc.clone()),
        }
    }
}

fn line<T: Serialize>(v: &T) -> String {
    // Serializing these plain structs cannot fail (non-finite floats become null).
    let mut s = serde_json::to_string(v).unwrap_or_else(|_| "{}".into());
    s.push_str("\r\n");
    s
}

/// The `VERSION` line sent on connect.
pub fn version_line() -> String {
    line(&Version {
        class: "VERSION",
        release: env!("CARGO_PKG_VERSION"),
        rev: env!("CARGO_PKG_VERSION"),
        proto_major: PROTO_MAJOR,
        proto_minor: PROTO_MINOR,
    })
}

/// The `ATT` line of a report.
pub fn att_line(r: &HeadingReport) -> String {
    line(&Att::of(r))
}

/// The `DEVICES` line: the one device, this sensor.
fn devices_line(shared: &Shared) -> String {
    let activated = shared.started.to_rfc3339_opts(SecondsFormat::Millis, true);
    line(&serde_json::json!({
        "class": "DEVICES",
        "devices": [{
            "class": "DEVICE",
            "path": DEVICE,
            "driver": "skycompass",
            "activated": activated,
        }],
    }))
}

/// The `WATCH` line for the client's policy.
fn watch_line(enable: bool) -> String {
    line(&serde_json::json!({
        "class": "WATCH",
        "enable": enable,
        "json": enable,
        "nmea": false,
        "raw": 0,
        "scaled": false,
        "timing": false,
        "split24": false,
        "pps": false,
    }))
}

fn error_line(message: &str) -> String {
    line(&serde_json::json!({ "class": "ERROR", "message": message }))
}

/// The `POLL` line: no fix (this is no GNSS receiver), the newest ATT in `att`.
fn poll_line(shared: &Shared) -> String {
    let latest = shared
        .latest
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    let att: Vec<Att> = latest.iter().map(|r| Att::of(r)).collect();
    line(&serde_json::json!({
        "class": "POLL",
        "time": chrono::Utc::now().to_rfc3339_opts(SecondsFormat::Millis, true),
        "active": att.len(),
        "tpv": [],
        "gst": [],
        "sky": [],
        "att": att,
    }))
}

/// One gpsd client: watching or not.
#[derive(Debug, Default)]
pub(crate) struct GpsdSession {
    watching: bool,
}

impl GpsdSession {
    /// `?WATCH` with its optional JSON argument.
    fn watch(&mut self, arg: &str, shared: &Shared) -> Vec<String> {
        if arg.is_empty() {
            return vec![watch_line(self.watching)];
        }
        let Some(arg) = arg.strip_prefix('=') else {
            return vec![error_line("?WATCH takes =<JSON object>")];
        };
        let policy: serde_json::Value = match serde_json::from_str(arg) {
            Ok(v @ serde_json::Value::Object(_)) => v,
            _ => return vec![error_line(&format!("?WATCH: {arg} is not a JSON object"))],
        };
        let flag = |k: &str| policy.get(k).and_then(serde_json::Value::as_bool);
        let enable = flag("enable").unwrap_or(true);
        // JSON is the only report format here; a watch that turns it off watches nothing.
        self.watching = enable && flag("json") != Some(false);
        if self.watching {
            vec![devices_line(shared), watch_line(true)]
        } else {
            vec![watch_line(false)]
        }
    }
}

impl ClientSession for GpsdSession {
    fn greeting(&mut self) -> Option<String> {
        Some(version_line())
    }

    fn report(&mut self, r: &HeadingReport) -> Option<String> {
        self.watching.then(|| att_line(r))
    }

    fn streams(&self) -> bool {
        self.watching
    }

    fn command(&mut self, cmd: &str, shared: &Shared) -> Vec<String> {
        let name_end = cmd
            .find(|c: char| !(c.is_ascii_alphabetic() || c == '?'))
            .unwrap_or(cmd.len());
        let (name, arg) = cmd.split_at(name_end);
        match name {
            "?WATCH" => self.watch(arg.trim(), shared),
            "?POLL" => vec![poll_line(shared)],
            "?DEVICES" => vec![devices_line(shared)],
            "?VERSION" => vec![version_line()],
            _ => {
                let shown: String = cmd.chars().take(64).collect();
                vec![error_line(&format!("Unrecognized request '{shown}'"))]
            }
        }
    }
}

/// One gpsd JSON client's conversation without its socket: the same command splitter,
/// line limit and session as a TCP client of [`serve_tcp`]. For tests and fuzzing of the
/// command handling.
pub struct Conversation {
    session: GpsdSession,
    pending: Vec<u8>,
    shared: Shared,
    _stop: tokio::sync::watch::Sender<bool>,
}

impl Conversation {
    /// A new client's conversation and the greeting it is sent on connect.
    pub fn new(
        metrics: Arc<crate::service::metrics::Metrics>,
        health: Arc<super::Health>,
    ) -> (Self, Option<String>) {
        let (stop, shutdown) = tokio::sync::watch::channel(false);
        let mut session = GpsdSession::default();
        let greeting = session.greeting();
        let conversation = Self {
            session,
            pending: Vec::new(),
            shared: Shared::new(&super::PublishConfig::default(), metrics, health, shutdown),
            _stop: stop,
        };
        (conversation, greeting)
    }

    /// The answers to the next bytes the client sends (a command may span several calls).
    /// Err with the reason when the connection would be dropped.
    pub fn input(&mut self, bytes: &[u8]) -> Result<Vec<String>, String> {
        let commands =
            super::split_commands(&mut self.pending, bytes).map_err(|e| e.to_string())?;
        Ok(commands
            .iter()
            .flat_map(|c| self.session.command(c, &self.shared))
            .collect())
    }

    /// What the client is sent of a report (nothing unless it watches).
    pub fn report(&mut self, r: &HeadingReport) -> Option<String> {
        self.session.report(r)
    }
}

/// Serves gpsd JSON clients until shutdown.
pub(crate) async fn serve_tcp(
    listener: TcpListener,
    tx: broadcast::Sender<Arc<HeadingReport>>,
    shared: Shared,
) {
    let kind = ClientKind {
        sink: Sink::TcpJson,
        session: Arc::new(|| Box::new(GpsdSession::default())),
    };
    super::serve_clients(listener, tx, shared, kind).await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::publish::testutil::report;

    #[test]
    fn att_fields() {
        let text = att_line(&report(7, Some(12.5)));
        assert!(text.ends_with("}\r\n"), "{text:?}");
        // libgps finds the class by this exact text and reads keys in order.
        assert!(
            text.starts_with(
                "{\"class\":\"ATT\",\"device\":\"skycompass\",\"heading\":12.5,\"time\":"
            ),
            "{text}"
        );
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["class"], "ATT");
        assert_eq!(v["heading"], 12.5);
        assert_eq!(v["status"], "valid");
        assert_eq!(v["mode"], "tracking");
        assert_eq!(v["error"], serde_json::Value::Null);
        assert_eq!(v["time"], "2026-06-21T00:00:00.700Z");
        let v: serde_json::Value = serde_json::from_str(&att_line(&report(8, None))).unwrap();
        assert!(v.get("heading").is_none(), "{v}");
        assert_eq!(v["status"], "invalid");
        assert_eq!(v["mode"], serde_json::Value::Null);
        assert!(v["error"].as_str().unwrap().contains("usable units"));
        let v: serde_json::Value = serde_json::from_str(&version_line()).unwrap();
        assert_eq!(v["class"], "VERSION");
        assert_eq!(v["proto_major"], 3);
    }
}
