//! Sun position from time and place: NREL's Solar Position Algorithm (SPA, ±0.0003°) through the
//! `solar-positioning` crate. Azimuth is clockwise from true north, elevation is the apparent,
//! refraction-corrected value (DESIGN.md §1).

use chrono::{DateTime, Datelike, Timelike, Utc};
use solar_positioning::{delta_t, Location, RefractionCorrection, SolarPositions};

/// Observer position on the WGS-84 ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Position {
    /// Latitude in degrees, north positive.
    pub lat: f64,
    /// Longitude in degrees, east positive.
    pub lon: f64,
    /// Height above sea level in metres.
    #[serde(default)]
    pub alt: f64,
}

/// Atmospheric conditions for the refraction correction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Atmosphere {
    /// Pressure in hPa.
    pub pressure_hpa: f64,
    /// Temperature in °C.
    pub temperature_c: f64,
}

impl Default for Atmosphere {
    fn default() -> Self {
        Self {
            pressure_hpa: 1013.25,
            temperature_c: 15.0,
        }
    }
}

/// Where the sun stands for an observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunAngles {
    /// Azimuth, degrees clockwise from true north, [0, 360).
    pub azimuth_deg: f64,
    /// Apparent elevation above the horizon, degrees.
    pub elevation_deg: f64,
}

/// Errors of the sun position computation.
#[derive(Debug, thiserror::Error)]
pub enum SunError {
    /// The position or time is outside what SPA accepts.
    #[error("sun position for {time} at lat {lat}, lon {lon}, alt {alt} m: {reason}")]
    Invalid {
        /// The requested time.
        time: DateTime<Utc>,
        /// Latitude.
        lat: f64,
        /// Longitude.
        lon: f64,
        /// Altitude.
        alt: f64,
        /// What SPA said.
        reason: String,
    },
}

/// `t` with a leap second (chrono's second 59 with 1e9 ns or more, as `23:59:60` parses) clamped
/// to the last nanosecond of second 59. UTC leap seconds have no place in the solar position's
/// time scale, and chrono's arithmetic treats them unevenly.
pub fn clamp_leap_second(t: DateTime<Utc>) -> DateTime<Utc> {
    if t.nanosecond() >= 1_000_000_000 {
        t.with_nanosecond(999_999_999).unwrap_or(t)
    } else {
        t
    }
}

/// Topocentric sun position by SPA with ΔT estimated for the date and refraction corrected for
/// `atmosphere` (or none when `None`).
pub fn sun_position(
    time: &DateTime<Utc>,
    pos: &Position,
    atmosphere: Option<Atmosphere>,
) -> Result<SunAngles, SunError> {
    let err = |reason: String| SunError::Invalid {
        time: *time,
        lat: pos.lat,
        lon: pos.lon,
        alt: pos.alt,
        reason,
    };
    let dt =
        delta_t::estimate_from_date(time.year(), time.month()).map_err(|e| err(e.to_string()))?;
    sun_position_with_delta_t(time, pos, atmosphere, dt)
}

/// As [`sun_position`] with an explicit ΔT = TT − UT1 in seconds.
pub fn sun_position_with_delta_t(
    time: &DateTime<Utc>,
    pos: &Position,
    atmosphere: Option<Atmosphere>,
    delta_t_s: f64,
) -> Result<SunAngles, SunError> {
    let time = &clamp_leap_second(*time);
    let err = |reason: String| SunError::Invalid {
        time: *time,
        lat: pos.lat,
        lon: pos.lon,
        alt: pos.alt,
        reason,
    };
    let refraction = match atmosphere {
        Some(a) => Some(
            RefractionCorrection::new(a.pressure_hpa, a.temperature_c)
                .map_err(|e| err(e.to_string()))?,
        ),
        None => None,
    };
    // A longitude in (180, 360] east is the same meridian west of Greenwich.
    let longitude = if pos.lon > 180.0 && pos.lon <= 360.0 {
        pos.lon - 360.0
    } else {
        pos.lon
    };
    let location = Location {
        latitude: pos.lat,
        longitude,
    };
    let p = SolarPositions::new()
        .at(time, location, pos.alt, delta_t_s, refraction)
        .map_err(|e| err(e.to_string()))?;
    Ok(SunAngles {
        azimuth_deg: p.azimuth(),
        elevation_deg: p.elevation_angle(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `23:59:60` gives the sun of the second before it; 200° east is 160° west.
    #[test]
    fn leap_seconds_and_longitudes_past_180() {
        let leap = chrono::DateTime::parse_from_rfc3339("2016-12-31T23:59:60.5Z")
            .unwrap()
            .with_timezone(&Utc);
        assert!(leap.nanosecond() >= 1_000_000_000);
        let clamped = clamp_leap_second(leap);
        assert_eq!(clamped.to_rfc3339(), "2016-12-31T23:59:59.999999999+00:00");
        let before: DateTime<Utc> = "2016-12-31T23:59:59.999999999Z".parse().unwrap();
        let pos = Position {
            lat: -33.9,
            lon: 200.0,
            alt: 0.0,
        };
        let west = Position { lon: -160.0, ..pos };
        let a = sun_position(&leap, &pos, None).unwrap();
        let b = sun_position(&before, &west, None).unwrap();
        assert!(a.azimuth_deg.is_finite());
        assert!((a.azimuth_deg - b.azimuth_deg).abs() < 1e-9);
        assert!((a.elevation_deg - b.elevation_deg).abs() < 1e-9);
    }

    /// The example of the SPA paper (Reda & Andreas 2004, Table A5.1): 17 Oct 2003 12:30:30 at
    /// UTC−7, Golden CO, ΔT = 67 s, 820 hPa, 11 °C → zenith 50.11162°, azimuth 194.34024°.
    #[test]
    fn spa_paper_example() {
        let t: DateTime<Utc> = "2003-10-17T19:30:30Z".parse().unwrap();
        let pos = Position {
            lat: 39.742476,
            lon: -105.1786,
            alt: 1830.14,
        };
        let atm = Atmosphere {
            pressure_hpa: 820.0,
            temperature_c: 11.0,
        };
        let s = sun_position_with_delta_t(&t, &pos, Some(atm), 67.0).unwrap();
        assert!(
            (s.azimuth_deg - 194.34024).abs() < 1e-4,
            "{}",
            s.azimuth_deg
        );
        assert!((90.0 - s.elevation_deg - 50.11162).abs() < 1e-4);
    }

    /// NREL's spa.c reference positions shipped in fixtures/spa (ΔT = 0, 1000 hPa, 10 °C).
    #[test]
    fn nrel_reference_table() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/fixtures/spa/nrel_reference.csv"
        ))
        .unwrap();
        let atm = Atmosphere {
            pressure_hpa: 1000.0,
            temperature_c: 10.0,
        };
        let mut n = 0;
        let (mut worst_az, mut worst_zen) = (0f64, 0f64);
        for line in text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        {
            let f: Vec<&str> = line.split(',').collect();
            let t: DateTime<Utc> = f[0].parse().unwrap();
            let pos = Position {
                lat: f[1].parse().unwrap(),
                lon: f[2].parse().unwrap(),
                alt: 0.0,
            };
            let az: f64 = f[3].parse().unwrap();
            let zen: f64 = f[4].parse().unwrap();
            let s = sun_position_with_delta_t(&t, &pos, Some(atm), 0.0).unwrap();
            let daz = crate::geometry::angles::heading_diff_deg(s.azimuth_deg, az).abs();
            // Azimuth is ill-defined for a sun at the zenith; the table has none so close.
            worst_az = worst_az.max(daz);
            worst_zen = worst_zen.max((90.0 - s.elevation_deg - zen).abs());
            n += 1;
        }
        assert!(n > 500, "only {n} reference rows");
        assert!(worst_az < 1e-4, "worst azimuth error {worst_az}°");
        assert!(worst_zen < 1e-4, "worst zenith error {worst_zen}°");
    }

    #[test]
    fn invalid_latitude_is_an_error() {
        let t: DateTime<Utc> = "2024-06-21T12:00:00Z".parse().unwrap();
        let e = sun_position(
            &t,
            &Position {
                lat: 95.0,
                lon: 0.0,
                alt: 0.0,
            },
            None,
        )
        .unwrap_err();
        assert!(e.to_string().contains("lat 95"));
    }
}
