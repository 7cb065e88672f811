//! The `skycompass_msgs` messages of a recording (definitions in
//! `msg/skycompass_msgs/msg/`): [`FrameMetadataMsg`] on `/camera/metadata` and [`HeadingMsg`]
//! on `/skycompass/heading`, with their conversions from and to what the rest of the program
//! holds (the frame's metadata, the engine's solution, the heading as JSON).

use super::{CdrError, Decoder, Encoder, Header};
use crate::engine::{HeadingSolution, SolveMode};
use crate::formats::recording::{FrameMeta, MetadataRecord};

/// `skycompass_msgs/msg/FrameMetadata`: a frame's camera settings and readout.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameMetadataMsg {
    /// The image's stamp and frame.
    pub header: Header,
    /// The camera's pixel format name; empty when not known.
    pub pixel_format: String,
    /// Significant bits per pixel; 0 when not known.
    pub bits: u8,
    /// Exposure time, µs; NaN when not known.
    pub exposure_us: f64,
    /// Analog gain, dB; NaN when not known.
    pub gain_db: f64,
    /// Whether `device_timestamp_ns` holds a value.
    pub has_device_timestamp: bool,
    /// The camera's own timestamp, ns.
    pub device_timestamp_ns: u64,
    /// The camera's serial number; empty when not known.
    pub camera_serial: String,
    /// Whether `frame_counter` holds a value.
    pub has_frame_counter: bool,
    /// The camera's frame counter.
    pub frame_counter: u64,
    /// `DeviceTemperature`, °C; NaN when not known.
    pub device_temperature_c: f64,
    /// GenICam `ReverseX`.
    pub reverse_x: bool,
    /// GenICam `ReverseY`.
    pub reverse_y: bool,
    /// Full sensor width, raw pixels; 0 when not given.
    pub sensor_width: u32,
    /// Full sensor height, raw pixels; 0 when not given.
    pub sensor_height: u32,
    /// ROI column offset; −1 when not given.
    pub offset_x: i64,
    /// ROI row offset; −1 when not given.
    pub offset_y: i64,
}

fn nan_for(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl FrameMetadataMsg {
    /// The message of a frame's format and metadata, with the image's `header`.
    pub(crate) fn from_record(header: Header, r: &MetadataRecord) -> Self {
        let m = &r.meta;
        FrameMetadataMsg {
            header,
            pixel_format: r.pixel_format.clone().unwrap_or_default(),
            bits: r.bits.and_then(|b| u8::try_from(b).ok()).unwrap_or(0),
            exposure_us: nan_for(m.exposure_us),
            gain_db: nan_for(m.gain_db),
            has_device_timestamp: m.device_timestamp_ns.is_some(),
            device_timestamp_ns: m.device_timestamp_ns.unwrap_or(0),
            camera_serial: m.camera_serial.clone().unwrap_or_default(),
            has_frame_counter: m.frame_id.is_some(),
            frame_counter: m.frame_id.unwrap_or(0),
            device_temperature_c: nan_for(m.device_temperature_c),
            reverse_x: m.reverse_x,
            reverse_y: m.reverse_y,
            sensor_width: m.sensor_width.unwrap_or(0),
            sensor_height: m.sensor_height.unwrap_or(0),
            offset_x: m.offset_x.map_or(-1, i64::from),
            offset_y: m.offset_y.map_or(-1, i64::from),
        }
    }

    /// The frame's format and metadata, or why a field holds no possible value.
    pub(crate) fn to_record(&self) -> Result<MetadataRecord, String> {
        let offset = |name: &str, v: i64| -> Result<Option<u32>, String> {
            match v {
                -1 => Ok(None),
                v => u32::try_from(v)
                    .map(Some)
                    .map_err(|_| format!("{name} {v} is neither -1 nor a pixel offset")),
            }
        };
        if !matches!(self.bits, 0 | 8 | 12 | 16) {
            return Err(format!("bits {} is not 8, 12 or 16", self.bits));
        }
        Ok(MetadataRecord {
            pixel_format: (!self.pixel_format.is_empty()).then(|| self.pixel_format.clone()),
            bits: (self.bits != 0).then_some(u32::from(self.bits)),
            meta: FrameMeta {
                exposure_us: finite(self.exposure_us),
                gain_db: finite(self.gain_db),
                device_timestamp_ns: self
                    .has_device_timestamp
                    .then_some(self.device_timestamp_ns),
                camera_serial: (!self.camera_serial.is_empty()).then(|| self.camera_serial.clone()),
                frame_id: self.has_frame_counter.then_some(self.frame_counter),
                reverse_x: self.reverse_x,
                reverse_y: self.reverse_y,
                sensor_width: (self.sensor_width != 0).then_some(self.sensor_width),
                sensor_height: (self.sensor_height != 0).then_some(self.sensor_height),
                offset_x: offset("offset_x", self.offset_x)?,
                offset_y: offset("offset_y", self.offset_y)?,
                device_temperature_c: finite(self.device_temperature_c),
            },
        })
    }
}

/// Encodes a frame's metadata as little-endian CDR with its encapsulation header.
pub fn encode_frame_metadata(m: &FrameMetadataMsg) -> Vec<u8> {
    let mut e = Encoder::with_capacity(
        m.header.frame_id.len() + m.pixel_format.len() + m.camera_serial.len() + 128,
    );
    e.header(&m.header);
    e.string(&m.pixel_format);
    e.u8(m.bits);
    e.f64(m.exposure_us);
    e.f64(m.gain_db);
    e.bool(m.has_device_timestamp);
    e.u64(m.device_timestamp_ns);
    e.string(&m.camera_serial);
    e.bool(m.has_frame_counter);
    e.u64(m.frame_counter);
    e.f64(m.device_temperature_c);
    e.bool(m.reverse_x);
    e.bool(m.reverse_y);
    e.u32(m.sensor_width);
    e.u32(m.sensor_height);
    e.i64(m.offset_x);
    e.i64(m.offset_y);
    e.buf
}

/// Decodes a CDR `skycompass_msgs/msg/FrameMetadata`, checking every length.
pub fn decode_frame_metadata(data: &[u8]) -> Result<FrameMetadataMsg, CdrError> {
    let mut d = Decoder::new(data)?;
    Ok(FrameMetadataMsg {
        header: d.header()?,
        pixel_format: d.string("pixel_format")?,
        bits: d.u8("bits")?,
        exposure_us: d.f64("exposure_us")?,
        gain_db: d.f64("gain_db")?,
        has_device_timestamp: d.bool("has_device_timestamp")?,
        device_timestamp_ns: d.u64("device_timestamp_ns")?,
        camera_serial: d.string("camera_serial")?,
        has_frame_counter: d.bool("has_frame_counter")?,
        frame_counter: d.u64("frame_counter")?,
        device_temperature_c: d.f64("device_temperature_c")?,
        reverse_x: d.bool("reverse_x")?,
        reverse_y: d.bool("reverse_y")?,
        sensor_width: d.u32("sensor_width")?,
        sensor_height: d.u32("sensor_height")?,
        offset_x: d.i64("offset_x")?,
        offset_y: d.i64("offset_y")?,
    })
}

/// `skycompass_msgs/msg/HeadingSolution`: the engine's answer for one frame. Floats without a
/// value are NaN.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeadingMsg {
    /// The frame's capture time; the vehicle body's frame.
    pub header: Header,
    /// A heading the data supports.
    pub valid: bool,
    /// True heading, degrees clockwise from north.
    pub heading_deg: f64,
    /// The half-turn alternative.
    pub heading_alt_deg: f64,
    /// 1-σ of the heading.
    pub heading_std_deg: f64,
    /// Whether the half-turn choice is safe.
    pub ambiguity_resolved: bool,
    /// Brightness contrast behind the half-turn choice.
    pub ambiguity_margin: f64,
    /// Sun bearing from forward, clockwise.
    pub sun_bearing_deg: f64,
    /// Its half-turn alternative.
    pub sun_bearing_alt_deg: f64,
    /// Fitted sun elevation.
    pub sun_elevation_deg: f64,
    /// Its 1-σ.
    pub sun_elevation_std_deg: f64,
    /// Sun azimuth used.
    pub sun_azimuth_deg: f64,
    /// Sun elevation computed.
    pub sun_elevation_expected_deg: f64,
    /// Fitted turbidity A.
    pub turbidity_a: f64,
    /// Fitted k1.
    pub k1: f64,
    /// Fitted k2.
    pub k2: f64,
    /// RMS AOP residual, degrees.
    pub residual_rms_deg: f64,
    /// Reduced χ² of the residual.
    pub residual_chi2: f64,
    /// Similarity coefficient, 0..1.
    pub similarity: f64,
    /// Units in the fit.
    pub units_used: u32,
    /// Units of the FOV left out.
    pub units_rejected: u32,
    /// Of which saturated.
    pub rejected_saturated: u32,
    /// Of which dark.
    pub rejected_dark: u32,
    /// Of which weakly polarized.
    pub rejected_low_dop: u32,
    /// `cold`, `tracking` or empty.
    pub mode: String,
    /// Iterations of the final refinement.
    pub iterations: u32,
    /// Empty when valid, else the failure's reason tag (as in the JSON output).
    pub error_reason: String,
    /// The failure in words.
    pub error_message: String,
    /// What became of the sun disc: `used`, `not_visible`, `rejected`, `disabled`; empty in
    /// recordings written before the field existed.
    pub sun_disc: String,
    /// Why the disc is not visible or was rejected.
    pub sun_disc_reason: String,
    /// Sun bearing from the disc, degrees.
    pub sun_disc_bearing_deg: f64,
    /// Its 1-σ.
    pub sun_disc_bearing_std_deg: f64,
    /// Sun elevation from the disc, degrees.
    pub sun_disc_elevation_deg: f64,
    /// Degrees of heading per pixel of lens error at the disc.
    pub sun_disc_heading_deg_per_px: f64,
    /// Share of the FOV's units that entered the fit, 0..1 (NaN in recordings from before
    /// the field).
    pub usable_sky_fraction: f64,
}

fn count(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

impl HeadingMsg {
    /// The message of `solution`, with `header`.
    pub fn from_solution(header: Header, s: &HeadingSolution) -> Self {
        let reason = s
            .error
            .as_ref()
            .and_then(|e| serde_json::to_value(e).ok())
            .and_then(|v| v["reason"].as_str().map(str::to_owned))
            .unwrap_or_default();
        HeadingMsg {
            header,
            valid: s.is_valid(),
            heading_deg: nan_for(s.heading_deg),
            heading_alt_deg: nan_for(s.heading_alt_deg),
            heading_std_deg: nan_for(s.heading_std_deg),
            ambiguity_resolved: s.ambiguity_resolved,
            ambiguity_margin: s.ambiguity_margin,
            sun_bearing_deg: nan_for(s.sun_bearing_deg),
            sun_bearing_alt_deg: nan_for(s.sun_bearing_alt_deg),
            sun_elevation_deg: nan_for(s.sun_elevation_deg),
            sun_elevation_std_deg: nan_for(s.sun_elevation_std_deg),
            sun_azimuth_deg: nan_for(s.sun_azimuth_deg),
            sun_elevation_expected_deg: nan_for(s.sun_elevation_expected_deg),
            turbidity_a: nan_for(s.a),
            k1: nan_for(s.k1),
            k2: nan_for(s.k2),
            residual_rms_deg: nan_for(s.residual_rms_deg),
            residual_chi2: nan_for(s.residual_chi2),
            similarity: nan_for(s.similarity),
            units_used: count(s.units_used),
            units_rejected: count(s.units_rejected),
            rejected_saturated: count(s.rejected.saturated),
            rejected_dark: count(s.rejected.dark),
            rejected_low_dop: count(s.rejected.low_dop),
            mode: match s.mode {
                Some(SolveMode::Cold) => "cold".into(),
                Some(SolveMode::Tracking) => "tracking".into(),
                None => String::new(),
            },
            iterations: count(s.iterations),
            error_reason: reason,
            error_message: s
                .error
                .as_ref()
                .map(ToString::to_string)
                .unwrap_or_default(),
            sun_disc: s.sun_disc.status.name().into(),
            sun_disc_reason: s.sun_disc.reason.map(|r| r.to_string()).unwrap_or_default(),
            sun_disc_bearing_deg: nan_for(s.sun_disc.bearing_deg),
            sun_disc_bearing_std_deg: nan_for(s.sun_disc.bearing_std_deg),
            sun_disc_elevation_deg: nan_for(s.sun_disc.elevation_deg),
            sun_disc_heading_deg_per_px: nan_for(s.sun_disc.heading_deg_per_px),
            usable_sky_fraction: s.usable_sky_fraction,
        }
    }

    /// The heading as the JSON output names its fields (`heading_deg`, `A`, `rejected`, …;
    /// null for NaN), with `error` an object of `reason` and `message`, or null.
    pub fn to_json(&self) -> serde_json::Value {
        let f = |v: f64| finite(v).map_or(serde_json::Value::Null, serde_json::Value::from);
        let error = if self.error_reason.is_empty() && self.error_message.is_empty() {
            serde_json::Value::Null
        } else {
            serde_json::json!({"reason": self.error_reason, "message": self.error_message})
        };
        serde_json::json!({
            "heading_deg": f(self.heading_deg),
            "heading_alt_deg": f(self.heading_alt_deg),
            "ambiguity_resolved": self.ambiguity_resolved,
            "ambiguity_margin": f(self.ambiguity_margin),
            "heading_std_deg": f(self.heading_std_deg),
            "sun_bearing_deg": f(self.sun_bearing_deg),
            "sun_bearing_alt_deg": f(self.sun_bearing_alt_deg),
            "sun_elevation_deg": f(self.sun_elevation_deg),
            "sun_elevation_std_deg": f(self.sun_elevation_std_deg),
            "sun_azimuth_deg": f(self.sun_azimuth_deg),
            "sun_elevation_expected_deg": f(self.sun_elevation_expected_deg),
            "A": f(self.turbidity_a),
            "k1": f(self.k1),
            "k2": f(self.k2),
            "residual_rms_deg": f(self.residual_rms_deg),
            "residual_chi2": f(self.residual_chi2),
            "similarity": f(self.similarity),
            "units_used": self.units_used,
            "units_rejected": self.units_rejected,
            "rejected": {
                "saturated": self.rejected_saturated,
                "dark": self.rejected_dark,
                "low_dop": self.rejected_low_dop,
            },
            "mode": if self.mode.is_empty() {
                serde_json::Value::Null
            } else {
                self.mode.clone().into()
            },
            "iterations": self.iterations,
            "usable_sky_fraction": f(self.usable_sky_fraction),
            "error": error,
            "sun_disc": if self.sun_disc.is_empty() {
                serde_json::Value::Null
            } else {
                serde_json::json!({
                    "status": self.sun_disc,
                    "reason": if self.sun_disc_reason.is_empty() {
                        serde_json::Value::Null
                    } else {
                        self.sun_disc_reason.clone().into()
                    },
                    "bearing_deg": f(self.sun_disc_bearing_deg),
                    "bearing_std_deg": f(self.sun_disc_bearing_std_deg),
                    "elevation_deg": f(self.sun_disc_elevation_deg),
                    "heading_deg_per_px": f(self.sun_disc_heading_deg_per_px),
                })
            },
        })
    }
}

/// Encodes a heading solution as little-endian CDR with its encapsulation header.
pub fn encode_heading(m: &HeadingMsg) -> Vec<u8> {
    let mut e = Encoder::with_capacity(
        m.header.frame_id.len()
            + m.mode.len()
            + m.error_reason.len()
            + m.error_message.len()
            + m.sun_disc_reason.len()
            + 320,
    );
    e.header(&m.header);
    e.bool(m.valid);
    e.f64(m.heading_deg);
    e.f64(m.heading_alt_deg);
    e.f64(m.heading_std_deg);
    e.bool(m.ambiguity_resolved);
    e.f64_array(&[
        m.ambiguity_margin,
        m.sun_bearing_deg,
        m.sun_bearing_alt_deg,
        m.sun_elevation_deg,
        m.sun_elevation_std_deg,
        m.sun_azimuth_deg,
        m.sun_elevation_expected_deg,
        m.turbidity_a,
        m.k1,
        m.k2,
        m.residual_rms_deg,
        m.residual_chi2,
        m.similarity,
    ]);
    for v in [
        m.units_used,
        m.units_rejected,
        m.rejected_saturated,
        m.rejected_dark,
        m.rejected_low_dop,
    ] {
        e.u32(v);
    }
    e.string(&m.mode);
    e.u32(m.iterations);
    e.string(&m.error_reason);
    e.string(&m.error_message);
    e.string(&m.sun_disc);
    e.string(&m.sun_disc_reason);
    e.f64_array(&[
        m.sun_disc_bearing_deg,
        m.sun_disc_bearing_std_deg,
        m.sun_disc_elevation_deg,
        m.sun_disc_heading_deg_per_px,
    ]);
    e.f64(m.usable_sky_fraction);
    e.buf
}

/// Decodes a CDR `skycompass_msgs/msg/HeadingSolution`, checking every length. A message
/// that ends after `error_message` (written before the sun disc fields were appended) reads
/// with `sun_disc` empty and its figures NaN.
pub fn decode_heading(data: &[u8]) -> Result<HeadingMsg, CdrError> {
    let mut d = Decoder::new(data)?;
    let mut m = HeadingMsg {
        header: d.header()?,
        valid: d.bool("valid")?,
        heading_deg: d.f64("heading_deg")?,
        heading_alt_deg: d.f64("heading_alt_deg")?,
        heading_std_deg: d.f64("heading_std_deg")?,
        ambiguity_resolved: d.bool("ambiguity_resolved")?,
        ambiguity_margin: d.f64("ambiguity_margin")?,
        sun_bearing_deg: d.f64("sun_bearing_deg")?,
        sun_bearing_alt_deg: d.f64("sun_bearing_alt_deg")?,
        sun_elevation_deg: d.f64("sun_elevation_deg")?,
        sun_elevation_std_deg: d.f64("sun_elevation_std_deg")?,
        sun_azimuth_deg: d.f64("sun_azimuth_deg")?,
        sun_elevation_expected_deg: d.f64("sun_elevation_expected_deg")?,
        turbidity_a: d.f64("turbidity_a")?,
        k1: d.f64("k1")?,
        k2: d.f64("k2")?,
        residual_rms_deg: d.f64("residual_rms_deg")?,
        residual_chi2: d.f64("residual_chi2")?,
        similarity: d.f64("similarity")?,
        units_used: d.u32("units_used")?,
        units_rejected: d.u32("units_rejected")?,
        rejected_saturated: d.u32("rejected_saturated")?,
        rejected_dark: d.u32("rejected_dark")?,
        rejected_low_dop: d.u32("rejected_low_dop")?,
        mode: d.string("mode")?,
        iterations: d.u32("iterations")?,
        error_reason: d.string("error_reason")?,
        error_message: d.string("error_message")?,
        sun_disc: String::new(),
        sun_disc_reason: String::new(),
        sun_disc_bearing_deg: f64::NAN,
        sun_disc_bearing_std_deg: f64::NAN,
        sun_disc_elevation_deg: f64::NAN,
        sun_disc_heading_deg_per_px: f64::NAN,
        usable_sky_fraction: f64::NAN,
    };
    // Fewer bytes than the shortest string (length and NUL) left: at most the padding a
    // writer may add, no appended field.
    if d.remaining() >= 5 {
        m.sun_disc = d.string("sun_disc")?;
        m.sun_disc_reason = d.string("sun_disc_reason")?;
        m.sun_disc_bearing_deg = d.f64("sun_disc_bearing_deg")?;
        m.sun_disc_bearing_std_deg = d.f64("sun_disc_bearing_std_deg")?;
        m.sun_disc_elevation_deg = d.f64("sun_disc_elevation_deg")?;
        m.sun_disc_heading_deg_per_px = d.f64("sun_disc_heading_deg_per_px")?;
        m.usable_sky_fraction = d.f64_if_present("usable_sky_fraction")?;
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::super::Time;
    use super::*;

    fn header() -> Header {
        Header {
            stamp: Time {
                sec: 1_780_000_000,
                nanosec: 250_000_000,
            },
            frame_id: "camera".into(),
        }
    }

    fn full_record() -> MetadataRecord {
        MetadataRecord {
            pixel_format: Some("Mono12p".into()),
            bits: Some(12),
            meta: FrameMeta {
                exposure_us: Some(812.5),
                gain_db: Some(0.0),
                device_timestamp_ns: Some(u64::MAX - 3),
                camera_serial: Some("223400123".into()),
                frame_id: Some(0),
                reverse_x: true,
                reverse_y: false,
                sensor_width: Some(2448),
                sensor_height: Some(2048),
                offset_x: Some(0),
                offset_y: Some(224),
                device_temperature_c: Some(-12.25),
            },
        }
    }

    #[test]
    fn metadata_round_trips_with_every_field_set_or_unset() {
        let empty = MetadataRecord {
            pixel_format: None,
            bits: None,
            meta: FrameMeta::default(),
        };
        for record in [full_record(), empty] {
            let msg = FrameMetadataMsg::from_record(header(), &record);
            let bytes = encode_frame_metadata(&msg);
            let back = decode_frame_metadata(&bytes).unwrap();
            assert_eq!(back.header, header());
            assert_eq!(back.to_record().unwrap(), record);
        }
    }

    #[test]
    fn metadata_layout() {
        let msg = FrameMetadataMsg::from_record(header(), &full_record());
        let b = encode_frame_metadata(&msg);
        // stamp @0..8, frame_id "camera" @8..19, pad, pixel_format "Mono12p" (8) @20..32,
        // bits @32, pad to 40, exposure_us @40.
        assert_eq!(&b[4 + 20..4 + 24], &8u32.to_le_bytes());
        assert_eq!(&b[4 + 24..4 + 32], b"Mono12p\0");
        assert_eq!(b[4 + 32], 12);
        assert_eq!(&b[4 + 40..4 + 48], &812.5f64.to_le_bytes());
        for cut in 0..b.len() {
            assert!(decode_frame_metadata(&b[..cut]).is_err(), "{cut}");
        }
    }

    #[test]
    fn nonsense_values_are_refused() {
        let mut msg = FrameMetadataMsg::from_record(header(), &full_record());
        msg.offset_x = -2;
        assert_eq!(
            msg.to_record().unwrap_err(),
            "offset_x -2 is neither -1 nor a pixel offset"
        );
        msg.offset_x = 0;
        msg.bits = 10;
        assert_eq!(msg.to_record().unwrap_err(), "bits 10 is not 8, 12 or 16");
        // A bool byte of 2 is no bool.
        let good = encode_frame_metadata(&FrameMetadataMsg::from_record(header(), &full_record()));
        let mut bad = good.clone();
        let at = 4 + 56; // has_device_timestamp, after gain_db @48..56
        assert_eq!(bad[at], 1);
        bad[at] = 2;
        assert_eq!(
            decode_frame_metadata(&bad).unwrap_err(),
            CdrError::InvalidBool {
                field: "has_device_timestamp",
                value: 2
            }
        );
    }

    #[test]
    fn heading_round_trips_and_reads_as_json() {
        let mut m = HeadingMsg {
            header: header(),
            valid: true,
            heading_deg: 299.862654539676,
            heading_alt_deg: 119.862654539676,
            heading_std_deg: 0.0383,
            ambiguity_resolved: true,
            ambiguity_margin: 1.09,
            sun_bearing_deg: f64::NAN,
            units_used: 4000,
            units_rejected: 129,
            rejected_saturated: 111,
            rejected_low_dop: 18,
            mode: "cold".into(),
            iterations: 3,
            sun_disc: "used".into(),
            sun_disc_bearing_deg: 41.25,
            sun_disc_bearing_std_deg: 0.12,
            sun_disc_elevation_deg: 35.5,
            sun_disc_heading_deg_per_px: 0.12,
            usable_sky_fraction: 0.625,
            ..HeadingMsg::default()
        };
        let b = encode_heading(&m);
        let back = decode_heading(&b).unwrap();
        // NaN never compares equal: compare the bytes.
        assert_eq!(encode_heading(&back), b);
        let v = back.to_json();
        assert_eq!(v["heading_deg"], 299.862654539676);
        assert!(v["sun_bearing_deg"].is_null());
        assert_eq!(v["rejected"]["saturated"], 111);
        assert_eq!(v["mode"], "cold");
        assert_eq!(v["usable_sky_fraction"], 0.625);
        assert!(v["error"].is_null());
        assert_eq!(v["sun_disc"]["status"], "used");
        assert_eq!(v["sun_disc"]["bearing_deg"], 41.25);
        assert!(v["sun_disc"]["reason"].is_null());
        m.valid = false;
        m.mode.clear();
        m.error_reason = "residual_too_large".into();
        m.error_message = "no usable sky: the best fit leaves 20.0° RMS AOP residual".into();
        let v = decode_heading(&encode_heading(&m)).unwrap().to_json();
        assert_eq!(v["error"]["reason"], "residual_too_large");
        assert!(v["mode"].is_null());
        // Two older layouts read, every other cut is an error: a message that ends at
        // error_message (written before the sun disc fields), with up to 4 bytes of padding,
        // reads with the disc unreported and no usable sky fraction; one that ends after the
        // disc's fields (written before usable_sky_fraction), with up to 3 bytes of padding,
        // reads with the disc and the fraction NaN.
        let ok: Vec<usize> = (0..b.len())
            .filter(|&c| decode_heading(&b[..c]).is_ok())
            .collect();
        assert_eq!(ok.len(), 5 + 4, "{ok:?}");
        let (v1, v2) = ok.split_at(5);
        assert!(v1.windows(2).all(|w| w[1] == w[0] + 1), "{ok:?}");
        assert!(v2.windows(2).all(|w| w[1] == w[0] + 1), "{ok:?}");
        let old = decode_heading(&b[..v1[0]]).unwrap();
        assert_eq!(old.iterations, 3);
        assert!(old.sun_disc.is_empty() && old.sun_disc_bearing_deg.is_nan());
        assert!(old.usable_sky_fraction.is_nan());
        assert!(old.to_json()["sun_disc"].is_null());
        assert!(old.to_json()["usable_sky_fraction"].is_null());
        // The first layout ends exactly there: the appended strings are empty here (5 bytes
        // each), then the disc's four floats at 8-byte alignment, then the fraction.
        assert!(b.len() - v1[0] >= 10 + 32 + 8);
        let disc_only = decode_heading(&b[..v2[0]]).unwrap();
        assert_eq!(disc_only.sun_disc, "used");
        assert_eq!(disc_only.sun_disc_heading_deg_per_px, 0.12);
        assert!(disc_only.usable_sky_fraction.is_nan());
        assert_eq!(b.len() - v2[0], 8);
    }

    #[test]
    fn a_failed_solution_names_its_reason() {
        let s = HeadingSolution::failed_with(crate::engine::SolveFailure::Position {
            detail: "latitude 95° is outside [-90, 90]".into(),
        });
        let m = HeadingMsg::from_solution(header(), &s);
        assert!(!m.valid && m.heading_deg.is_nan());
        assert_eq!(m.error_reason, "position");
        assert_eq!(
            m.error_message,
            "live position refused: latitude 95° is outside [-90, 90]"
        );
    }
}
