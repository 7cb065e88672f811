//! NMEA 0183 in and out, without I/O.
//!
//! Out: `HDT` (true heading) and `THS` (true heading and status) with the heading in degrees
//! to two decimals, from a configurable [`Talker`] (default `IN`, integrated navigation, which
//! gpsd decodes; it drops the `HE` talker). In: [`parse`] reads GGA, RMC, HDT and the proprietary `$PASHR`
//! attitude sentence from any talker and reports everything else as [`Sentence::Other`].
//!
//! `$PASHR` (Trimble/Applanix/NovAtel/OxTS "RT300" attitude):
//! `$PASHR,hhmmss.sss,HHH.HH,T,RRR.RR,PPP.PP,heave,roll_acc,pitch_acc,heading_acc,gnss_q,imu*hh`.
//! The vendors' tables give the field layout but not the signs; NovAtel prints an explicit
//! sign on roll and pitch, and the common reading (e.g. the `nmea-kit` crate: roll negative =
//! port down, pitch negative = bow down) is roll positive right (starboard) side down and pitch
//! positive bow up, which is the convention of `crate::geometry::coordinates::Tilt`, so the angles pass
//! through unchanged. Applanix lets the user choose Tait-Bryan or TSS angles for this sentence;
//! the two differ only at large combined roll and pitch. The Ashtech form whose first field is
//! alphabetic (`$PASHR,ATT,…`, `$PASHR,POS,…`) is a different sentence and is reported as
//! [`Sentence::Other`].

use chrono::{NaiveDate, NaiveTime};
use std::fmt::Write as _;

/// The NMEA 0183 limit on a sentence, `$` to `<CR><LF>` inclusive.
pub const NMEA_MAX_LEN: usize = 82;

/// Longest sentence [`parse`] accepts (after trimming), in bytes. Receivers in high-precision
/// modes exceed [`NMEA_MAX_LEN`] (GGA with 7 decimals of minutes), so the default allows some
/// slack; anything longer is refused.
pub const DEFAULT_MAX_LEN: usize = 128;

/// How strict [`parse_with`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParseOptions {
    /// Refuse sentences without a `*hh` checksum.
    pub require_checksum: bool,
    /// Longest accepted sentence after trimming whitespace and CR/LF, bytes.
    pub max_len: usize,
}

impl Default for ParseOptions {
    fn default() -> Self {
        Self {
            require_checksum: true,
            max_len: DEFAULT_MAX_LEN,
        }
    }
}

/// A parsed sentence.
#[derive(Debug, Clone, PartialEq)]
pub enum Sentence {
    /// GGA: GNSS fix data.
    Gga {
        /// UTC time of the fix.
        time: Option<NaiveTime>,
        /// Latitude, degrees, north positive.
        lat: Option<f64>,
        /// Longitude, degrees, east positive.
        lon: Option<f64>,
        /// Antenna altitude above mean sea level, metres.
        alt_m: Option<f64>,
        /// Fix quality (0 = no fix, 1 = GNSS, 2 = DGNSS, 4 = RTK fixed, 5 = RTK float, …).
        quality: u8,
        /// Satellites in use.
        satellites: Option<u8>,
    },
    /// RMC: recommended minimum data.
    Rmc {
        /// UTC time of the fix.
        time: Option<NaiveTime>,
        /// UTC date of the fix.
        date: Option<NaiveDate>,
        /// Status `A` (and, from NMEA 2.3, a mode indicator other than `N`).
        valid: bool,
        /// Latitude, degrees, north positive.
        lat: Option<f64>,
        /// Longitude, degrees, east positive.
        lon: Option<f64>,
    },
    /// HDT: true heading.
    Hdt {
        /// True heading, degrees in [0, 360).
        heading_deg: f64,
    },
    /// `$PASHR`: attitude from an INS.
    Pashr {
        /// UTC time of the data.
        time: Option<NaiveTime>,
        /// Heading, degrees in [0, 360).
        heading_deg: f64,
        /// Roll, degrees, positive right side down.
        roll_deg: f64,
        /// Pitch, degrees, positive bow up.
        pitch_deg: f64,
        /// Field 3 is `T`: the heading is relative to true north.
        heading_true: bool,
        /// GNSS quality flag (field 10), when present.
        gnss_quality: Option<u8>,
        /// IMU alignment / status flag (field 11), when present; 0 means no inertial solution
        /// (Trimble "GPS only", Applanix "IMU out").
        imu_status: Option<u8>,
    },
    /// Any other well-formed sentence: its address field (`GPGSV`, `PASHR,ATT`, …).
    Other(String),
}

impl Sentence {
    /// The sentence type without the talker (`GGA`, `RMC`, `HDT`, `PASHR`, or the address of
    /// another sentence).
    pub fn kind(&self) -> &str {
        match self {
            Sentence::Gga { .. } => "GGA",
            Sentence::Rmc { .. } => "RMC",
            Sentence::Hdt { .. } => "HDT",
            Sentence::Pashr { .. } => "PASHR",
            Sentence::Other(s) => s,
        }
    }
}

/// Why a line is not a usable sentence.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NmeaError {
    /// Nothing but whitespace.
    #[error("empty line")]
    Empty,
    /// Longer than allowed.
    #[error("sentence is {len} bytes long, at most {max} accepted")]
    TooLong {
        /// Length after trimming.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// Bytes outside printable ASCII.
    #[error("not printable ASCII")]
    NotAscii,
    /// Does not start with `$`.
    #[error("does not start with '$'")]
    NoStart,
    /// No `*hh` and a checksum is required.
    #[error("{sentence}: no checksum")]
    MissingChecksum {
        /// The address field, or what there is of it.
        sentence: String,
    },
    /// The `*hh` is not two hex digits.
    #[error("{sentence}: checksum field '{field}' is not two hex digits")]
    BadChecksumField {
        /// The address field.
        sentence: String,
        /// What follows the `*`.
        field: String,
    },
    /// The checksum does not match the sentence.
    #[error("{sentence}: checksum {given:02X} in the sentence, {computed:02X} computed")]
    ChecksumMismatch {
        /// The address field.
        sentence: String,
        /// The sentence's checksum.
        given: u8,
        /// The XOR of the bytes between `$` and `*`.
        computed: u8,
    },
    /// The address field is neither `ttsss` nor proprietary `P…`.
    #[error("address field '{0}' is not a talker and sentence type")]
    BadAddress(String),
    /// A known sentence with too few fields.
    #[error("{sentence}: {got} fields, at least {expected} expected (truncated?)")]
    TooFewFields {
        /// Sentence type.
        sentence: &'static str,
        /// Fields after the address.
        got: usize,
        /// Required.
        expected: usize,
    },
    /// One field of a known sentence is wrong.
    #[error("{sentence} field {index} ({name}) '{value}': {reason}")]
    Field {
        /// Sentence type.
        sentence: &'static str,
        /// Field number, 1 = the first after the address.
        index: usize,
        /// What the field holds.
        name: &'static str,
        /// The field's text (at most 24 bytes of it).
        value: String,
        /// What is wrong.
        reason: &'static str,
    },
}

/// XOR of the bytes of `body` (the text between `$` and `*`).
pub fn checksum(body: &str) -> u8 {
    body.bytes().fold(0, |a, b| a ^ b)
}

/// Appends `*hh\r\n` to a sentence that starts with `$`.
fn finish(mut s: String) -> String {
    let c = checksum(s.get(1..).unwrap_or(""));
    let _ = write!(s, "*{c:02X}\r\n");
    s
}

/// A heading rounded to two decimals and wrapped into [0, 360); None when not finite.
fn heading_field(heading_deg: f64) -> Option<f64> {
    if !heading_deg.is_finite() {
        return None;
    }
    let mut h = (heading_deg.rem_euclid(360.0) * 100.0).round() / 100.0;
    if h >= 360.0 {
        h -= 360.0;
    }
    Some(h)
}

/// The two-character talker of the sentences we send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Talker([u8; 2]);

impl Talker {
    /// `IN`: integrated navigation. gpsd (3.22) decodes HDT and THS from it.
    pub const DEFAULT: Talker = Talker(*b"IN");

    /// The talker as text.
    pub fn as_str(&self) -> &str {
        // Only ASCII upper-case letters and digits get in (see `FromStr`).
        std::str::from_utf8(&self.0).unwrap_or("IN")
    }
}

impl Default for Talker {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl std::str::FromStr for Talker {
    type Err = String;

    /// Two upper-case ASCII letters or digits (`IN`, `HC`, `GP`, …).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.as_bytes() {
            &[a, b]
                if [a, b]
                    .iter()
                    .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit()) =>
            {
                Ok(Talker([a, b]))
            }
            _ => Err(format!(
                "\"{s}\" is not an NMEA talker: two upper-case letters or digits such as \"IN\""
            )),
        }
    }
}

/// The THS mode indicator of a valid heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ThsMode {
    /// `A`: autonomous, a live measurement.
    #[default]
    Autonomous,
    /// `S`: simulator (simulated or replayed data).
    Simulator,
}

impl ThsMode {
    fn letter(self) -> &'static str {
        match self {
            ThsMode::Autonomous => "A",
            ThsMode::Simulator => "S",
        }
    }
}

/// `$ttHDT,hhh.hh,T*hh\r\n`: true heading, degrees, wrapped into [0, 360). A heading that is
/// not finite leaves the field empty.
pub fn hdt(talker: Talker, heading_deg: f64) -> String {
    let mut s = String::with_capacity(24);
    s.push('$');
    s.push_str(talker.as_str());
    s.push_str("HDT,");
    if let Some(h) = heading_field(heading_deg) {
        let _ = write!(s, "{h:.2}");
    }
    s.push_str(",T");
    finish(s)
}

/// `$ttTHS,hhh.hh,A*hh\r\n`: true heading and status. `mode` (`A` live, `S` simulated or
/// replayed) when `valid` and the heading is known and finite, else `V` (not valid); the
/// heading field is empty when `heading_deg` is None or not finite.
pub fn ths(talker: Talker, heading_deg: Option<f64>, valid: bool, mode: ThsMode) -> String {
    let h = heading_deg.and_then(heading_field);
    let mut s = String::with_capacity(24);
    s.push('$');
    s.push_str(talker.as_str());
    s.push_str("THS,");
    if let Some(h) = h {
        let _ = write!(s, "{h:.2}");
    }
    s.push(',');
    s.push_str(if valid && h.is_some() {
        mode.letter()
    } else {
        "V"
    });
    finish(s)
}

/// Parses one sentence with the default options (checksum required, at most
/// [`DEFAULT_MAX_LEN`] bytes).
pub fn parse(line: &str) -> Result<Sentence, NmeaError> {
    parse_with(line, &ParseOptions::default())
}

/// Parses one sentence. Leading and trailing whitespace and CR/LF are ignored; a `*hh`
/// checksum, when present, must match.
pub fn parse_with(line: &str, opts: &ParseOptions) -> Result<Sentence, NmeaError> {
    let s = line.trim();
    if s.is_empty() {
        return Err(NmeaError::Empty);
    }
    if s.len() > opts.max_len {
        return Err(NmeaError::TooLong {
            len: s.len(),
            max: opts.max_len,
        });
    }
    if !s.bytes().all(|b| (0x20..0x7f).contains(&b)) {
        return Err(NmeaError::NotAscii);
    }
    let Some(rest) = s.strip_prefix('$') else {
        return Err(NmeaError::NoStart);
    };
    // All bytes are ASCII from here on: byte indices are char boundaries.
    let (body, given) = match rest.find('*') {
        Some(i) => (&rest[..i], Some(&rest[i + 1..])),
        None => (rest, None),
    };
    let address = body.split(',').next().unwrap_or("");
    let short = |a: &str| a.chars().take(16).collect::<String>();
    match given {
        Some(field) => {
            let valid_hex = field.len() == 2 && field.bytes().all(|b| b.is_ascii_hexdigit());
            let Some(given) = valid_hex
                .then(|| u8::from_str_radix(field, 16).ok())
                .flatten()
            else {
                return Err(NmeaError::BadChecksumField {
                    sentence: short(address),
                    field: short(field),
                });
            };
            let computed = checksum(body);
            if given != computed {
                return Err(NmeaError::ChecksumMismatch {
                    sentence: short(address),
                    given,
                    computed,
                });
            }
        }
        None if opts.require_checksum => {
            return Err(NmeaError::MissingChecksum {
                sentence: short(address),
            });
        }
        None => {}
    }

    let fields: Vec<&str> = body.split(',').collect();
    let f = Fields {
        all: &fields,
        sentence: "",
    };
    let address_ok = |a: &str| {
        !a.is_empty()
            && a.bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit())
    };
    if !address_ok(address) {
        return Err(NmeaError::BadAddress(short(address)));
    }
    if address.starts_with('P') {
        if address == "PASHR" {
            let first = fields.get(1).copied().unwrap_or("");
            if first
                .bytes()
                .next()
                .is_some_and(|b| b.is_ascii_alphabetic())
            {
                return Ok(Sentence::Other(format!("PASHR,{}", short(first))));
            }
            return parse_pashr(Fields {
                sentence: "PASHR",
                ..f
            });
        }
        return Ok(Sentence::Other(address.to_string()));
    }
    if address.len() != 5 || !address.as_bytes()[..2].iter().all(u8::is_ascii_uppercase) {
        return Err(NmeaError::BadAddress(short(address)));
    }
    match &address[2..] {
        "GGA" => parse_gga(Fields {
            sentence: "GGA",
            ..f
        }),
        "RMC" => parse_rmc(Fields {
            sentence: "RMC",
            ..f
        }),
        "HDT" => parse_hdt(Fields {
            sentence: "HDT",
            ..f
        }),
        _ => Ok(Sentence::Other(address.to_string())),
    }
}

/// The fields of one sentence; index 0 is the address.
#[derive(Clone, Copy)]
struct Fields<'a> {
    all: &'a [&'a str],
    sentence: &'static str,
}

impl<'a> Fields<'a> {
    fn need(&self, expected: usize) -> Result<(), NmeaError> {
        let got = self.all.len().saturating_sub(1);
        if got < expected {
            return Err(NmeaError::TooFewFields {
                sentence: self.sentence,
                got,
                expected,
            });
        }
        Ok(())
    }

    fn get(&self, i: usize) -> &'a str {
        self.all.get(i).copied().unwrap_or("")
    }

    fn err(&self, index: usize, name: &'static str, reason: &'static str) -> NmeaError {
        NmeaError::Field {
            sentence: self.sentence,
            index,
            name,
            value: self.get(index).chars().take(24).collect(),
            reason,
        }
    }

    /// A decimal number, None when the field is empty.
    fn num(&self, i: usize, name: &'static str) -> Result<Option<f64>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        let plain = s
            .bytes()
            .all(|b| b.is_ascii_digit() || b == b'.' || b == b'-' || b == b'+');
        match s.parse::<f64>() {
            Ok(v) if plain && v.is_finite() => Ok(Some(v)),
            _ => Err(self.err(i, name, "not a number")),
        }
    }

    /// A decimal number that must be present.
    fn req_num(&self, i: usize, name: &'static str) -> Result<f64, NmeaError> {
        self.num(i, name)?
            .ok_or_else(|| self.err(i, name, "missing"))
    }

    /// A small unsigned integer, None when empty.
    fn int(&self, i: usize, name: &'static str) -> Result<Option<u8>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        if !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(self.err(i, name, "not an unsigned integer"));
        }
        s.parse::<u8>()
            .map(Some)
            .map_err(|_| self.err(i, name, "out of range"))
    }

    /// `hhmmss[.s…]`, None when empty.
    fn time(&self, i: usize) -> Result<Option<NaiveTime>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        let bad = || self.err(i, "time", "not hhmmss.sss");
        let (hms, frac) = match s.split_once('.') {
            Some((a, b)) => (a, b),
            None => (s, ""),
        };
        if hms.len() != 6
            || !hms.bytes().all(|b| b.is_ascii_digit())
            || !frac.bytes().all(|b| b.is_ascii_digit())
        {
            return Err(bad());
        }
        let d = |k: usize| u32::from(hms.as_bytes()[k] - b'0');
        let (h, m, sec) = (d(0) * 10 + d(1), d(2) * 10 + d(3), d(4) * 10 + d(5));
        let mut nanos = 0u32;
        for (k, b) in frac.bytes().take(9).enumerate() {
            nanos += u32::from(b - b'0') * 10u32.pow(8 - k as u32);
        }
        // A leap second (ss = 60) is chrono's 59 s with nanoseconds past 1e9.
        let t = if sec == 60 {
            NaiveTime::from_hms_nano_opt(h, m, 59, 1_000_000_000 + nanos)
        } else {
            NaiveTime::from_hms_nano_opt(h, m, sec, nanos)
        };
        t.map(Some)
            .ok_or_else(|| self.err(i, "time", "out of range"))
    }

    /// `ddmmyy`, None when empty. Two-digit years 80–99 are 19xx, the rest 20xx.
    fn date(&self, i: usize) -> Result<Option<NaiveDate>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        if s.len() != 6 || !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(self.err(i, "date", "not ddmmyy"));
        }
        let d = |k: usize| u32::from(s.as_bytes()[k] - b'0');
        let (day, month, yy) = (d(0) * 10 + d(1), d(2) * 10 + d(3), d(4) * 10 + d(5));
        let year = if yy >= 80 { 1900 + yy } else { 2000 + yy } as i32;
        NaiveDate::from_ymd_opt(year, month, day)
            .map(Some)
            .ok_or_else(|| self.err(i, "date", "no such date"))
    }

    /// `(d)ddmm.mmm` at `i` with its hemisphere letter at `i + 1`, as signed degrees.
    fn coord(&self, i: usize, lat: bool) -> Result<Option<f64>, NmeaError> {
        let (name, hname, max, pos, neg) = if lat {
            ("latitude", "N/S", 90.0, "N", "S")
        } else {
            ("longitude", "E/W", 180.0, "E", "W")
        };
        let (value, hemi) = (self.get(i), self.get(i + 1));
        if value.is_empty() && hemi.is_empty() {
            return Ok(None);
        }
        if value.is_empty() {
            return Err(self.err(i, name, "missing"));
        }
        if !value.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
            return Err(self.err(i, name, "not a number"));
        }
        let v: f64 = value
            .parse()
            .map_err(|_| self.err(i, name, "not a number"))?;
        let deg = (v / 100.0).floor();
        let min = v - deg * 100.0;
        let out = deg + min / 60.0;
        if min >= 60.0 || out > max {
            return Err(self.err(i, name, "out of range"));
        }
        match hemi {
            h if h == pos => Ok(Some(out)),
            h if h == neg => Ok(Some(-out)),
            "" => Err(self.err(i + 1, hname, "missing")),
            _ => Err(self.err(i + 1, hname, "not a hemisphere")),
        }
    }

    /// A heading in [0, 360] (360 wraps to 0).
    fn heading(&self, i: usize) -> Result<f64, NmeaError> {
        let h = self.req_num(i, "heading")?;
        if !(0.0..=360.0).contains(&h) {
            return Err(self.err(i, "heading", "outside [0, 360]"));
        }
        Ok(if h == 360.0 { 0.0 } else { h })
    }

    /// An angle in [-180, 180].
    fn angle(&self, i: usize, name: &'static str) -> Result<f64, NmeaError> {
        let a = self.req_num(i, name)?;
        if !(-180.0..=180.0).contains(&a) {
            return Err(self.err(i, name, "outside [-180, 180]"));
        }
        Ok(a)
    }
}

fn parse_gga(f: Fields<'_>) -> Result<Sentence, NmeaError> {
    // time, lat, N/S, lon, E/W, quality, sats, HDOP, alt, M, separation, M, age, station.
    f.need(14)?;
    let time = f.time(1)?;
    let lat = f.coord(2, true)?;
    let lon = f.coord(4, false)?;
    let quality = f.int(6, "fix quality")?.unwrap_or(0);
    let satellites = f.int(7, "satellites")?;
    let alt_m = f.num(9, "altitude")?;
    Ok(Sentence::Gga {
        time,
        lat,
        lon,
        alt_m,
        quality,
        satellites,
    })
}

fn parse_rmc(f: Fields<'_>) -> Result<Sentence, NmeaError> {
    // time, status, lat, N/S, lon, E/W, speed, course, date, variation, E/W[, mode[, nav]].
    f.need(11)?;
    let time = f.time(1)?;
    let status = match f.get(2) {
        "A" => true,
        "V" | "" => false,
        _ => return Err(f.err(2, "status", "not A or V")),
    };
    let lat = f.coord(3, true)?;
    let lon = f.coord(5, false)?;
    let date = f.date(9)?;
    // NMEA 2.3 mode indicator: N = data not valid.
    let mode_ok = f.get(12) != "N";
    Ok(Sentence::Rmc {
        time,
        date,
        valid: status && mode_ok,
        lat,
        lon,
    })
}

fn parse_hdt(f: Fields<'_>) -> Result<Sentence, NmeaError> {
    f.need(1)?;
    let heading_deg = f.heading(1)?;
    match f.get(2) {
        "T" | "" => Ok(Sentence::Hdt { heading_deg }),
        _ => Err(f.err(2, "T", "not T")),
    }
}

fn parse_pashr(f: Fields<'_>) -> Result<Sentence, NmeaError> {
    // time, heading, T, roll, pitch, heave, roll acc, pitch acc, heading acc, GNSS q[, IMU].
    f.need(10)?;
    let time = f.time(1)?;
    let heading_deg = f.heading(2)?;
    let heading_true = match f.get(3) {
        "T" => true,
        "" => false,
        _ => return Err(f.err(3, "true heading flag", "not T")),
    };
    let roll_deg = f.angle(4, "roll")?;
    let pitch_deg = f.angle(5, "pitch")?;
    let gnss_quality = f.int(10, "GNSS quality")?;
    let imu_status = f.int(11, "IMU status")?;
    Ok(Sentence::Pashr {
        time,
        heading_deg,
        roll_deg,
        pitch_deg,
        heading_true,
        gnss_quality,
        imu_status,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GGA: &str = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47";
    const RMC: &str = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A";

    fn with_checksum(body: &str) -> String {
        format!("${body}*{:02X}", checksum(body))
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn classic_gga() {
        let Sentence::Gga {
            time,
            lat,
            lon,
            alt_m,
            quality,
            satellites,
        } = parse(GGA).unwrap()
        else {
            panic!("not GGA")
        };
        assert_eq!(time, NaiveTime::from_hms_opt(12, 35, 19));
        close(lat.unwrap(), 48.0 + 7.038 / 60.0);
        close(lon.unwrap(), 11.0 + 31.0 / 60.0);
        close(alt_m.unwrap(), 545.4);
        assert_eq!(quality, 1);
        assert_eq!(satellites, Some(8));
    }

    #[test]
    fn classic_rmc() {
        let Sentence::Rmc {
            time,
            date,
            valid,
            lat,
            lon,
        } = parse(&format!("  {RMC}\r\n")).unwrap()
        else {
            panic!("not RMC")
        };
        assert_eq!(time, NaiveTime::from_hms_opt(12, 35, 19));
        assert_eq!(date, NaiveDate::from_ymd_opt(1994, 3, 23));
        assert!(valid);
        close(lat.unwrap(), 48.1173);
        close(lon.unwrap(), 11.0 + 31.0 / 60.0);
    }

    #[test]
    fn southern_western_and_other_talkers() {
        let s = with_checksum("GNRMC,000000.50,A,3351.000,S,15112.600,W,0,0,010125,,,A");
        let Sentence::Rmc { lat, lon, time, .. } = parse(&s).unwrap() else {
            panic!()
        };
        close(lat.unwrap(), -(33.0 + 51.0 / 60.0));
        close(lon.unwrap(), -(151.0 + 12.6 / 60.0));
        assert_eq!(time, NaiveTime::from_hms_milli_opt(0, 0, 0, 500));
        // Mode N: not valid even with status A.
        let s = with_checksum("GARMC,000000,A,3351.000,S,15112.600,W,0,0,010125,,,N");
        assert!(matches!(
            parse(&s).unwrap(),
            Sentence::Rmc { valid: false, .. }
        ));
        let s = with_checksum("INHDT,274.07,T");
        assert_eq!(
            parse(&s).unwrap(),
            Sentence::Hdt {
                heading_deg: 274.07
            }
        );
        assert_eq!(
            parse("$GPGSV,1,1,00*79").unwrap(),
            Sentence::Other("GPGSV".into())
        );
    }

    #[test]
    fn pashr_novatel_example() {
        // NovAtel OEM7 documentation example.
        let s = "$PASHR,163029.000,158.09,T,-0.30,+0.31,+0.01,0.029,0.029,0.059,1,1*3B";
        assert_eq!(
            parse(s).unwrap(),
            Sentence::Pashr {
                time: NaiveTime::from_hms_opt(16, 30, 29),
                heading_deg: 158.09,
                roll_deg: -0.30,
                pitch_deg: 0.31,
                heading_true: true,
                gnss_quality: Some(1),
                imu_status: Some(1),
            }
        );
        // Ten fields (older firmware without the IMU flag).
        let s = with_checksum("PASHR,010203.5,10.5,T,1.0,-2.0,0.0,0.1,0.1,0.2,2");
        assert!(matches!(
            parse(&s).unwrap(),
            Sentence::Pashr {
                imu_status: None,
                ..
            }
        ));
        // The Ashtech ATT form is another sentence.
        let s = with_checksum("PASHR,ATT,88536.0000,345.9640,0.0390,-0.9052,0.0024,0.0144,0");
        assert_eq!(parse(&s).unwrap(), Sentence::Other("PASHR,ATT".into()));
    }

    #[test]
    fn output_sentences() {
        let he: Talker = "HE".parse().unwrap();
        let a = ThsMode::Autonomous;
        assert_eq!(hdt(he, 123.454), "$HEHDT,123.45,T*1E\r\n");
        assert_eq!(ths(he, Some(123.45), true, a), "$HETHS,123.45,A*1C\r\n");
        assert_eq!(ths(he, None, false, a), "$HETHS,,V*14\r\n");
        assert_eq!(ths(he, Some(10.0), false, a), "$HETHS,10.00,V*3B\r\n");
        // Checksums computed independently (Python) for the default talker and the simulator mode.
        let t = Talker::DEFAULT;
        assert_eq!(hdt(t, 123.454), "$INHDT,123.45,T*14\r\n");
        let sim = ThsMode::Simulator;
        assert_eq!(ths(t, Some(123.45), true, sim), "$INTHS,123.45,S*04\r\n");
        assert_eq!(ths(t, Some(123.45), false, sim), "$INTHS,123.45,V*01\r\n");
        for bad in ["", "H", "he", "HEX", "H-", "ÄB"] {
            assert!(bad.parse::<Talker>().is_err(), "{bad}");
        }
        // Wrapping and rounding stay in [0, 360).
        assert!(hdt(t, 359.999).starts_with("$INHDT,0.00,T*"));
        assert!(hdt(t, -90.0).starts_with("$INHDT,270.00,T*"));
        assert!(hdt(t, f64::NAN).starts_with("$INHDT,,T*"));
        assert!(ths(t, Some(f64::INFINITY), true, a).starts_with("$INTHS,,V*"));
        // Our output parses back with its checksum.
        for h in [0.0, 0.004, 45.5, 180.0, 359.99] {
            let Sentence::Hdt { heading_deg } = parse(&hdt(t, h)).unwrap() else {
                panic!()
            };
            close(heading_deg, (h * 100.0f64).round() / 100.0);
            assert!(matches!(
                parse(&ths(t, Some(h), true, a)).unwrap(),
                Sentence::Other(x) if x == "INTHS"
            ));
        }
    }

    #[test]
    fn checksum_rules() {
        let bad = GGA.replace("*47", "*48");
        assert!(matches!(
            parse(&bad),
            Err(NmeaError::ChecksumMismatch {
                given: 0x48,
                computed: 0x47,
                ..
            })
        ));
        let lower = GGA.replace("*47", "*4z");
        assert!(matches!(
            parse(&lower),
            Err(NmeaError::BadChecksumField { .. })
        ));
        let none = GGA.trim_end_matches("*47");
        assert!(matches!(
            parse(none),
            Err(NmeaError::MissingChecksum { .. })
        ));
        let lax = ParseOptions {
            require_checksum: false,
            ..Default::default()
        };
        assert!(matches!(
            parse_with(none, &lax).unwrap(),
            Sentence::Gga { .. }
        ));
        // Lowercase hex is accepted.
        assert!(
            parse("$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6a").is_ok()
        );
    }

    #[test]
    fn field_errors_name_sentence_and_field() {
        let s = with_checksum("GPGGA,123519,48x7.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        let e = parse(&s).unwrap_err();
        assert_eq!(
            e.to_string(),
            "GGA field 2 (latitude) '48x7.038': not a number"
        );
        let s = with_checksum("GPGGA,123519,4807.038,Q,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        assert!(parse(&s).unwrap_err().to_string().contains("field 3 (N/S)"));
        let s = with_checksum("GPGGA,126019,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        assert!(parse(&s).unwrap_err().to_string().contains("(time)"));
        let s = with_checksum("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,320394,003.1,W");
        assert!(parse(&s)
            .unwrap_err()
            .to_string()
            .contains("RMC field 9 (date)"));
        let s = with_checksum("HEHDT,361.0,T");
        assert!(parse(&s)
            .unwrap_err()
            .to_string()
            .contains("HDT field 1 (heading)"));
        let s = with_checksum("HEHDT,nan,T");
        assert!(parse(&s).unwrap_err().to_string().contains("not a number"));
        let s = with_checksum("GPGGA,123519,4867.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        assert!(parse(&s).unwrap_err().to_string().contains("out of range"));
    }

    #[test]
    fn truncated_empty_garbage_overlong() {
        let s = with_checksum("GPGGA,123519,4807.038,N");
        assert_eq!(
            parse(&s).unwrap_err(),
            NmeaError::TooFewFields {
                sentence: "GGA",
                got: 3,
                expected: 14
            }
        );
        assert!(matches!(
            parse(&GGA[..30]),
            Err(NmeaError::MissingChecksum { .. })
        ));
        assert_eq!(parse(""), Err(NmeaError::Empty));
        assert_eq!(parse(" \r\n"), Err(NmeaError::Empty));
        assert_eq!(parse("GPGGA,1*00"), Err(NmeaError::NoStart));
        assert_eq!(parse("$GP\u{e9}GA*00"), Err(NmeaError::NotAscii));
        assert_eq!(parse("$\x01\x02*03"), Err(NmeaError::NotAscii));
        assert!(matches!(parse("$*00"), Err(NmeaError::BadAddress(_))));
        assert!(matches!(
            parse(&with_checksum("gpgga,")),
            Err(NmeaError::BadAddress(_))
        ));
        assert!(matches!(
            parse(&with_checksum("G1GGA,1")),
            Err(NmeaError::BadAddress(_))
        ));
        let long = with_checksum(&format!("GPTXT,{}", "A".repeat(200)));
        assert!(matches!(parse(&long), Err(NmeaError::TooLong { .. })));
        let strict = ParseOptions {
            max_len: NMEA_MAX_LEN - 2,
            ..Default::default()
        };
        let s = with_checksum(
            "GNGGA,123519.00,4807.0380000,N,01131.0000000,E,4,12,0.9,545.412,M,46.912,M,1.0,0000",
        );
        assert!(matches!(
            parse_with(&s, &strict),
            Err(NmeaError::TooLong { .. })
        ));
        assert!(parse(&s).is_ok());
    }

    #[test]
    fn random_inputs_never_panic() {
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = || {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (x >> 33) as u32
        };
        let alphabet = b"$*,.-+0123456789ABCDEFGNPRSTVWHMa \r\n";
        let mut ok = 0;
        for round in 0..5000 {
            let len = (next() % 100) as usize;
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    let r = next();
                    if round % 2 == 0 {
                        (r & 0xff) as u8
                    } else {
                        alphabet[(r as usize) % alphabet.len()]
                    }
                })
                .collect();
            let text = String::from_utf8_lossy(&bytes);
            let _ = parse(&text);
            // Mutate a real sentence too, re-checksummed so the field parsers run.
            let mut body: Vec<u8> = RMC[1..RMC.len() - 3].bytes().collect();
            for _ in 0..3 {
                let k = (next() as usize) % body.len();
                body[k] = alphabet[(next() as usize) % (alphabet.len() - 3)];
            }
            let body = String::from_utf8_lossy(&body).replace('*', "");
            if parse_with(
                &with_checksum(&body),
                &ParseOptions {
                    require_checksum: false,
                    ..Default::default()
                },
            )
            .is_ok()
            {
                ok += 1;
            }
        }
        assert!(ok > 0);
    }
}
