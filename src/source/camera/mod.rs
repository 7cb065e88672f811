//! The GigE Vision polarization camera (LUCID PHX050S-P) as a frame source.
//!
//! This module holds what does not need the camera itself and is tested alone: choosing a
//! device from the discovered ones, the daemon's auto-exposure, the reconnection backoff and
//! the region of interest, the pixel format's name on the camera, and the network path
//! ([`link`]). [`gige`] drives a real camera through aravis (the `camera` cargo
//! feature); [`fake`] is an in-process GigE Vision camera speaking real GVCP/GVSP, serving
//! simulator frames, for tests and benchmarks.

#[cfg(feature = "camera")]
pub mod fake;
#[cfg(feature = "camera")]
pub mod gige;
pub mod link;

use crate::daemon_config::CameraSection;
use crate::pixel::{is_processed_polarization_name, PixelFormat};

/// The GigE Vision control (GVCP) port of every camera.
pub const GVCP_PORT: u16 = 3956;

/// The name that selects `format` among the pixel formats the camera `offered`: the configured
/// name when the camera offers it, else the generic GenICam name or LUCID's name for the same
/// raw mosaic (`Mono8` / `PolarizeMono8`), whichever it offers. The error names what it offers,
/// and says when all of it is processed output rather than the mosaic.
pub fn pixel_format_name<'a>(
    configured: &str,
    format: PixelFormat,
    offered: &'a [String],
) -> Result<&'a str, String> {
    let wanted = [configured, format.name(), format.lucid_name()];
    if let Some(name) = wanted
        .iter()
        .find_map(|w| offered.iter().find(|o| o.as_str() == *w))
    {
        return Ok(name.as_str());
    }
    let processed = offered
        .iter()
        .filter(|o| is_processed_polarization_name(o))
        .count();
    let note = if processed > 0 {
        format!(
            "; {processed} of those (Polarized…) are images the camera computes from the mosaic, not the mosaic"
        )
    } else {
        String::new()
    };
    Err(format!(
        "does not offer pixel format {} (source.camera.pixel_format) under either of its names ({}, {}); it offers {}{note}",
        configured,
        format.name(),
        format.lucid_name(),
        if offered.is_empty() {
            "none".to_string()
        } else {
            offered.join(", ")
        }
    ))
}
use std::time::Duration;

/// One device found by discovery.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DeviceEntry {
    /// aravis's device id (`Vendor-Model-Serial` or similar), which opens it.
    pub id: String,
    /// Vendor name.
    pub vendor: String,
    /// Model name.
    pub model: String,
    /// Serial number.
    pub serial: String,
    /// IP address.
    pub address: String,
    /// MAC address (aravis's physical id).
    pub mac: String,
}

/// The model the daemon looks for when no device is named.
pub const DEFAULT_MODEL: &str = "PHX050S";

/// Picks the device `selector` names among `found`: by serial number, IP address, MAC
/// address (case- and separator-insensitive) or aravis id; an empty selector takes the first
/// PHX050S-P. `None` when nothing matches (a user-defined name is then tried by aravis
/// itself, since discovery does not report it).
pub fn select_device<'a>(selector: &str, found: &'a [DeviceEntry]) -> Option<&'a DeviceEntry> {
    let sel = selector.trim();
    if sel.is_empty() {
        return found.iter().find(|d| {
            d.model.to_ascii_uppercase().contains(DEFAULT_MODEL) && d.model.ends_with("-P")
        });
    }
    let mac = |s: &str| {
        s.chars()
            .filter(|c| c.is_ascii_hexdigit())
            .collect::<String>()
            .to_ascii_lowercase()
    };
    let sel_mac = mac(sel);
    found.iter().find(|d| {
        d.serial == sel
            || d.address == sel
            || d.id == sel
            || (sel_mac.len() == 12 && mac(&d.mac) == sel_mac)
    })
}

/// A short list of what discovery found, for error messages.
pub fn describe_found(found: &[DeviceEntry]) -> String {
    if found.is_empty() {
        return "no GigE Vision device answered discovery".into();
    }
    let list: Vec<String> = found
        .iter()
        .map(|d| {
            format!(
                "{} {} serial {} at {} ({})",
                d.vendor, d.model, d.serial, d.address, d.mac
            )
        })
        .collect();
    format!("found: {}", list.join("; "))
}

/// The region of interest to request, `(offset_x, offset_y, width, height)`, checked against
/// the sensor size: the configured one, or the full sensor.
pub fn region(cfg: &CameraSection, sensor: (u32, u32)) -> Result<(u32, u32, u32, u32), String> {
    let (sw, sh) = sensor;
    if cfg.roi.is_empty() {
        return Ok((0, 0, sw, sh));
    }
    let [ox, oy, w, h] = [cfg.roi[0], cfg.roi[1], cfg.roi[2], cfg.roi[3]];
    if ox.saturating_add(w) > sw || oy.saturating_add(h) > sh {
        return Err(format!(
            "source.camera.roi = [{ox}, {oy}, {w}, {h}] does not fit the {sw}×{sh} sensor"
        ));
    }
    Ok((ox, oy, w, h))
}

/// Exponential backoff between reconnection attempts.
#[derive(Debug, Clone, PartialEq)]
pub struct Backoff {
    first: Duration,
    longest: Duration,
    next: Duration,
}

impl Backoff {
    /// Waits that start at `first` and double up to `longest`.
    pub fn new(first: Duration, longest: Duration) -> Self {
        Self {
            first,
            longest: longest.max(first),
            next: first,
        }
    }

    /// The wait before the next attempt; doubles the one after.
    pub fn next_wait(&mut self) -> Duration {
        let w = self.next;
        self.next = (self.next * 2).min(self.longest);
        w
    }

    /// Back to the first wait (after a success).
    pub fn reset(&mut self) {
        self.next = self.first;
    }
}

/// The daemon's auto-exposure: keeps the brightest sky (a high percentile of the pixels, so
/// that the saturated sun disc and its glare, a few thousand pixels, do not count) just below
/// saturation.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoExposure {
    target: f64,
    range_us: (f64, f64),
    settle_frames: u32,
    wait: u32,
}

/// Fraction of pixels above the level the auto-exposure regulates.
pub const BRIGHT_FRACTION: f64 = 0.005;

impl AutoExposure {
    /// Regulates the 99.5th-percentile level to `target` of full scale, exposure within
    /// `range_us`; after a change it waits `settle_frames` frames for the camera to apply it.
    pub fn new(target: f64, range_us: (f64, f64), settle_frames: u32) -> Self {
        Self {
            target,
            range_us,
            settle_frames,
            wait: 0,
        }
    }

    /// The exposure to set after a frame whose bright level (fraction of full scale, from
    /// [`bright_level`]) was `level` at exposure `current_us`; `None` keeps it.
    pub fn update(&mut self, level: f64, current_us: f64) -> Option<f64> {
        if self.wait > 0 {
            self.wait -= 1;
            return None;
        }
        if !(level.is_finite() && current_us.is_finite() && current_us > 0.0) {
            return None;
        }
        // Saturated: the true level is unknown, so halve. Otherwise scale toward the target
        // (the sensor is linear), at most ×2 per step, with a dead band of ±5 %.
        let ratio = if level >= 0.995 {
            0.5
        } else {
            let r = self.target / level.max(1e-3);
            if (r - 1.0).abs() < 0.05 {
                return None;
            }
            r.clamp(0.5, 2.0)
        };
        let next = (current_us * ratio).clamp(self.range_us.0, self.range_us.1);
        if (next - current_us).abs() <= 1e-6 * current_us {
            return None;
        }
        self.wait = self.settle_frames;
        Some(next)
    }
}

/// The level (fraction of full scale) that [`BRIGHT_FRACTION`] of the sampled pixels reach,
/// from every `stride`-th pixel of every `stride`-th row of an 8- or 16-bit mosaic, the
/// sensor area outside the lens's image circle included (it is dark and does not raise the
/// level). `bits` is the significant bit depth of 16-bit samples.
pub fn bright_level(
    data: &[u8],
    width: usize,
    height: usize,
    bytes_per_pixel: usize,
    bits: u32,
    stride: usize,
) -> f64 {
    let stride = stride.max(1);
    let shift = bits.saturating_sub(8);
    let samples = (0..height).step_by(stride).flat_map(move |y| {
        (0..width).step_by(stride).filter_map(move |x| {
            let i = (y * width + x) * bytes_per_pixel;
            match bytes_per_pixel {
                1 => data.get(i).copied(),
                _ => data
                    .get(i..i + 2)
                    .map(|b| (u16::from_le_bytes([b[0], b[1]]) >> shift).min(255) as u8),
            }
        })
    });
    bright_level_of(samples)
}

/// The level (fraction of full scale) that [`BRIGHT_FRACTION`] of `samples` (the top 8
/// significant bits of each sampled pixel) reach; NaN without samples.
pub fn bright_level_of(samples: impl Iterator<Item = u8>) -> f64 {
    let mut hist = [0u32; 256];
    let mut n = 0u32;
    for v in samples {
        hist[usize::from(v)] += 1;
        n += 1;
    }
    if n == 0 {
        return f64::NAN;
    }
    let above = ((f64::from(n) * BRIGHT_FRACTION).ceil() as u32).max(1);
    let mut count = 0u32;
    for v in (0..256).rev() {
        count += hist[v];
        if count >= above {
            return (v as f64 + 0.5) / 256.0;
        }
    }
    0.0
}

/// A frame's capture time: the middle of its exposure, on the host clock.
///
/// aravis stamps a buffer with the host's real-time clock (`system_ns`, nanoseconds since the
/// Unix epoch) when the frame's GVSP leader arrives. The PHX050S-P's global shutter sends the
/// leader when the exposure has ended and the readout starts, so the host stamp is the end of
/// the exposure plus the network's latency (well under a millisecond on a direct link); the
/// middle of the exposure is half the exposure time earlier. At 50°/s of turn an uncorrected
/// 5 ms exposure puts the attitude reference of a recording 0.125° off. The camera's own
/// timestamp counts from its power-up on a clock of its own (or from a PTP master the host does
/// not have to be synchronised to), so it is recorded but not used for the time. Without a host
/// stamp (0), the time is now.
pub fn capture_time(system_ns: u64, exposure_us: Option<f64>) -> chrono::DateTime<chrono::Utc> {
    let arrival = match i64::try_from(system_ns) {
        Ok(ns) if ns > 0 => chrono::DateTime::from_timestamp_nanos(ns),
        _ => chrono::Utc::now(),
    };
    let half = exposure_us
        .filter(|e| e.is_finite() && *e > 0.0 && *e <= 10_000_000.0)
        .map_or(0, |e| (e * 500.0).round() as i64);
    arrival - chrono::Duration::nanoseconds(half)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_pixel_format_is_selected_by_whichever_name_the_camera_offers() {
        let generic = names(&["Mono8", "Mono12p", "Mono16"]);
        let lucid = names(&[
            "PolarizeMono8",
            "PolarizeMono12p",
            "PolarizedDolpAolp_Mono8",
            "PolarizedStokes_S0_S1_S2_Mono12",
        ]);
        let both = names(&["Mono8", "PolarizeMono8"]);
        let pick = |configured: &str, offered: &[String]| {
            let f = PixelFormat::from_name(configured).unwrap();
            pixel_format_name(configured, f, offered).map(str::to_string)
        };
        assert_eq!(pick("Mono8", &generic).as_deref(), Ok("Mono8"));
        assert_eq!(pick("Mono8", &lucid).as_deref(), Ok("PolarizeMono8"));
        assert_eq!(pick("PolarizeMono12p", &generic).as_deref(), Ok("Mono12p"));
        assert_eq!(pick("Mono12p", &lucid).as_deref(), Ok("PolarizeMono12p"));
        // Both offered: the configured one.
        assert_eq!(pick("PolarizeMono8", &both).as_deref(), Ok("PolarizeMono8"));
        assert_eq!(pick("Mono8", &both).as_deref(), Ok("Mono8"));
        // Not offered under any name.
        let e = pick("Mono16", &lucid).unwrap_err();
        assert!(e.contains("(Mono16, PolarizeMono16)"), "{e}");
        assert!(
            e.contains("it offers PolarizeMono8, PolarizeMono12p"),
            "{e}"
        );
        assert!(
            e.contains("2 of those (Polarized…) are images the camera computes"),
            "{e}"
        );
        let e = pick("Mono16", &[]).unwrap_err();
        assert!(e.ends_with("it offers none"), "{e}");
    }

    #[test]
    fn capture_time_is_the_middle_of_the_exposure() {
        let arrival = 1_750_507_200_123_456_789u64;
        let t = capture_time(arrival, Some(5000.0));
        assert_eq!(t.timestamp_nanos_opt(), Some(arrival as i64 - 2_500_000));
        assert_eq!(
            capture_time(arrival, None).timestamp_nanos_opt(),
            Some(arrival as i64)
        );
        assert_eq!(
            capture_time(arrival, Some(f64::NAN)).timestamp_nanos_opt(),
            Some(arrival as i64)
        );
        let now = chrono::Utc::now();
        assert!((capture_time(0, None) - now).num_seconds().abs() < 5);
    }

    fn entry(serial: &str, model: &str, addr: &str, mac: &str) -> DeviceEntry {
        DeviceEntry {
            id: format!("Lucid-{model}-{serial}"),
            vendor: "Lucid Vision Labs".into(),
            model: model.into(),
            serial: serial.into(),
            address: addr.into(),
            mac: mac.into(),
        }
    }

    #[test]
    fn selects_by_serial_ip_mac_id_or_first_polarization_model() {
        let found = [
            entry("111", "TRI050S-C", "10.0.0.2", "1c:0f:af:00:00:01"),
            entry("222", "PHX050S-P", "10.0.0.3", "1c:0f:af:00:00:02"),
            entry("333", "PHX050S-P", "10.0.0.4", "1c:0f:af:00:00:03"),
        ];
        assert_eq!(
            select_device("", &found).map(|d| &d.serial[..]),
            Some("222")
        );
        assert_eq!(
            select_device("333", &found).map(|d| &d.serial[..]),
            Some("333")
        );
        assert_eq!(
            select_device("10.0.0.2", &found).map(|d| &d.serial[..]),
            Some("111")
        );
        assert_eq!(
            select_device("1C-0F-AF-00-00-03", &found).map(|d| &d.serial[..]),
            Some("333")
        );
        assert_eq!(
            select_device("Lucid-PHX050S-P-222", &found).map(|d| &d.serial[..]),
            Some("222")
        );
        assert_eq!(select_device("444", &found), None);
        assert_eq!(select_device("", &found[..1]), None);
        assert!(describe_found(&found).contains("PHX050S-P serial 333 at 10.0.0.4"));
    }

    #[test]
    fn roi_must_fit_the_sensor() {
        let mut c = CameraSection::default();
        assert_eq!(region(&c, (2448, 2048)), Ok((0, 0, 2448, 2048)));
        c.roi = vec![200, 0, 2048, 2048];
        assert_eq!(region(&c, (2448, 2048)), Ok((200, 0, 2048, 2048)));
        c.roi = vec![402, 0, 2048, 2048];
        let e = region(&c, (2448, 2048)).unwrap_err();
        assert!(e.contains("does not fit the 2448×2048 sensor"), "{e}");
    }

    #[test]
    fn backoff_doubles_to_its_limit_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(500), Duration::from_secs(3));
        let waits: Vec<u128> = (0..5).map(|_| b.next_wait().as_millis()).collect();
        assert_eq!(waits, vec![500, 1000, 2000, 3000, 3000]);
        b.reset();
        assert_eq!(b.next_wait(), Duration::from_millis(500));
    }

    #[test]
    fn bright_level_ignores_a_small_saturated_sun() {
        // A 200×200 8-bit sky at 100, with a saturated 10×10 sun (0.25 % of the pixels).
        let (w, h) = (200usize, 200usize);
        let mut img = vec![100u8; w * h];
        for y in 50..60 {
            for x in 50..60 {
                img[y * w + x] = 255;
            }
        }
        let l = bright_level(&img, w, h, 1, 8, 1);
        assert!((l - 100.5 / 256.0).abs() < 1e-9, "{l}");
        // 16-bit samples with 12 significant bits read the same.
        let img16: Vec<u8> = img
            .iter()
            .flat_map(|&v| (u16::from(v) << 4).to_le_bytes())
            .collect();
        assert_eq!(bright_level(&img16, w, h, 2, 12, 1), l);
    }

    #[test]
    fn auto_exposure_converges_on_a_linear_sensor_and_respects_limits() {
        // A sensor whose bright sky level is 0.0004 of full scale per µs, saturating at 1.
        let sensor = |us: f64| (0.0004 * us).min(1.0);
        let mut ae = AutoExposure::new(0.8, (20.0, 50_000.0), 2);
        let mut us = 20_000.0; // far overexposed: level 1
        let mut changes = 0;
        for _ in 0..60 {
            if let Some(next) = ae.update(sensor(us), us) {
                us = next;
                changes += 1;
            }
        }
        assert!(
            (sensor(us) - 0.8).abs() < 0.8 * 0.05,
            "level {}",
            sensor(us)
        );
        assert!(changes <= 8, "{changes} changes");
        // Stable once there: no further change.
        for _ in 0..10 {
            assert_eq!(ae.update(sensor(us), us), None);
        }
        // A dark sky asks for more than the range allows: it stops at the longest exposure.
        let mut ae = AutoExposure::new(0.8, (20.0, 50_000.0), 0);
        let mut us = 10_000.0;
        for _ in 0..20 {
            if let Some(n) = ae.update(0.00001 * us, us) {
                us = n;
            }
        }
        assert_eq!(us, 50_000.0);
    }
}
