//! The sun disc as a measurement. After the polarization fit, the engine looks for the disc
//! where the fit (and SPA's elevation, when there is a time and place) puts the sun, for both
//! half-turn candidates, anywhere in the fisheye image (not only in the fitted FOV). A disc it
//! finds is turned into a direction through the inverse lens and the tilt in use: a sun
//! bearing with its own 1-σ (`[sun_disc] sigma_px` pixels of lens error through the lens's
//! derivative there), which
//!
//! * settles the half-turn outright: the candidate the disc agrees with is the heading;
//! * is fused with the polarization bearing (inverse-variance weights);
//! * cross-checks the solution: a disc that agrees with neither candidate within 3 combined σ,
//!   or whose elevation disagrees with SPA's by more than 3 of its σ, is an integrity failure
//!   (`sun_disc`), and the frame has no valid heading.

use super::{Engine, HeadingSolution, SolveFailure};
use crate::geometry::angles::{wrap_360, wrap_pi};
use crate::geometry::coordinates::{bearing_from_chi, levelling_rotation, sun_direction, Tilt};
use crate::geometry::sun::SunAngles;
use crate::measure::sun_disc::DiscRejection;
use crate::measure::sun_disc::{find_sun_disc, DiscLimits, DiscSearch, DiscWindow};
use crate::measure::Readout;
use crate::pixel::RawFrame;
use crate::solver::Params;
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// The sun disc's part in the solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunDiscConfig {
    /// Look for the disc and use it.
    pub enabled: bool,
    /// 1-σ of the disc's position from the lens model's accuracy, pixels of the configured
    /// lens: it sets the disc's bearing and elevation σ through the lens's derivative.
    pub sigma_px: f64,
}

impl Default for SunDiscConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_px: 1.0,
        }
    }
}

/// Largest angle between where the sun is predicted and where its disc may be found, degrees,
/// besides the fit's own uncertainty: the search window's half size.
const WINDOW_DEG: f64 = 10.0;

/// Extra elevation disagreement allowed when a tilt from an attitude source is in use (its
/// own error), degrees.
const TILT_ALLOWANCE_DEG: f64 = 1.0;

/// Largest width of a disc with its glare, degrees of the lens's scale at the disc.
const MAX_CORE_DEG: f64 = 8.0;

/// What became of the sun disc in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SunDiscStatus {
    /// Found, agreeing with the polarization fit, and fused into the heading.
    Used,
    /// Not in the image, or nothing disc-like where it should be.
    NotVisible,
    /// Something saturated where the sun should be that is not a usable disc, or a disc that
    /// disagrees with the solution (then the solution is invalid with reason `sun_disc`).
    Rejected,
    /// `[sun_disc] enabled = false`.
    Disabled,
}

impl SunDiscStatus {
    /// The status's name as the outputs write it.
    pub fn name(&self) -> &'static str {
        match self {
            SunDiscStatus::Used => "used",
            SunDiscStatus::NotVisible => "not_visible",
            SunDiscStatus::Rejected => "rejected",
            SunDiscStatus::Disabled => "disabled",
        }
    }
}

/// Why the sun disc is not visible or was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SunDiscReason {
    /// The frame has no fit to look from.
    NoFit,
    /// The sun is below the horizon.
    BelowHorizon,
    /// The sun is outside the image.
    OutsideImage,
    /// Nothing saturated where the sun should be.
    NothingSaturated,
    /// Something saturated that is not a usable disc.
    Detector(DiscRejection),
    /// The disc lies where the lens model has no direction.
    NoDirection,
    /// The disc's bearing agrees with neither half-turn candidate.
    Bearing {
        /// The disc's bearing, degrees.
        disc_deg: f64,
        /// The fit's.
        fit_deg: f64,
        /// Its half-turn alternative.
        alt_deg: f64,
        /// The smaller disagreement.
        off_deg: f64,
        /// 3 combined σ.
        limit_deg: f64,
    },
    /// The disc's elevation disagrees with the computed one.
    Elevation {
        /// The disc's elevation, degrees.
        disc_deg: f64,
        /// SPA's (or the given one).
        expected_deg: f64,
        /// The disagreement.
        off_deg: f64,
        /// The largest allowed.
        limit_deg: f64,
    },
}

impl std::fmt::Display for SunDiscReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SunDiscReason::NoFit => write!(f, "not looked for: the frame has no fit"),
            SunDiscReason::BelowHorizon => write!(f, "the sun is below the horizon"),
            SunDiscReason::OutsideImage => write!(f, "the sun is outside the image"),
            SunDiscReason::NothingSaturated => write!(
                f,
                "nothing saturated where the sun should be (hidden, or beyond the lens's field)"
            ),
            SunDiscReason::Detector(r) => r.fmt(f),
            SunDiscReason::NoDirection => {
                write!(f, "the disc lies where the lens model has no direction")
            }
            SunDiscReason::Bearing {
                disc_deg,
                fit_deg,
                alt_deg,
                off_deg,
                limit_deg,
            } => write!(
                f,
                "the sun disc's bearing {disc_deg:.2}° disagrees with the polarization's {fit_deg:.2}° (or {alt_deg:.2}°) by {off_deg:.2}°, beyond 3σ = {limit_deg:.2}°"
            ),
            SunDiscReason::Elevation {
                disc_deg,
                expected_deg,
                off_deg,
                limit_deg,
            } => write!(
                f,
                "the sun disc's elevation {disc_deg:.2}° disagrees with the computed {expected_deg:.2}° by {off_deg:.2}°, beyond {limit_deg:.2}° (wrong time, position or tilt, or a lens that does not match the frames)"
            ),
        }
    }
}

impl Serialize for SunDiscReason {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// The sun disc in one solution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SunDiscReport {
    /// Used, not visible, rejected or disabled.
    pub status: SunDiscStatus,
    /// Why it is not visible or was rejected.
    pub reason: Option<SunDiscReason>,
    /// The disc's centre on the full sensor, raw pixels (column, row).
    pub pixel: Option<[f64; 2]>,
    /// Sun bearing from the disc, clockwise from forward, degrees [0, 360).
    pub bearing_deg: Option<f64>,
    /// Its 1-σ, degrees.
    pub bearing_std_deg: Option<f64>,
    /// Sun elevation from the disc (in the levelled frame), degrees.
    pub elevation_deg: Option<f64>,
    /// Its 1-σ, degrees.
    pub elevation_std_deg: Option<f64>,
    /// Degrees of heading per pixel of lens error (principal point moved across the sun's
    /// azimuth): how much a 1-pixel lens error moves the disc's heading.
    pub heading_deg_per_px: Option<f64>,
}

impl SunDiscReport {
    /// A report of `status` without a disc, saying why.
    pub fn without(status: SunDiscStatus, reason: Option<SunDiscReason>) -> Self {
        Self {
            status,
            reason,
            pixel: None,
            bearing_deg: None,
            bearing_std_deg: None,
            elevation_deg: None,
            elevation_std_deg: None,
            heading_deg_per_px: None,
        }
    }

    /// The report of a frame that has no fit to look from.
    pub fn not_looked_for() -> Self {
        Self::without(SunDiscStatus::NotVisible, Some(SunDiscReason::NoFit))
    }
}

/// Where the fit puts the sun, for the disc search.
#[derive(Debug, Clone, Copy)]
pub(super) struct SunPrediction {
    /// The fit's χ and its half-turn alternative, radians.
    pub chis: [f64; 2],
    /// Elevation in the levelled frame, radians.
    pub elevation: f64,
    /// Its uncertainty, degrees (widens the search).
    pub elevation_uncertainty_deg: f64,
    /// The tilt in use.
    pub tilt: Option<Tilt>,
}

/// A disc turned into a direction.
#[derive(Debug, Clone, Copy)]
pub(super) struct DiscDirection {
    bearing_deg: f64,
    bearing_std_deg: f64,
    elevation_deg: f64,
    elevation_std_deg: f64,
}

fn to_sensor(r: Option<&Readout>, u: f64, v: f64) -> (f64, f64) {
    match r {
        None => (u, v),
        Some(r) => {
            let (mu, mv) = (u + f64::from(r.offset_x), v + f64::from(r.offset_y));
            let x = if r.reverse_x {
                f64::from(r.sensor_width) - 1.0 - mu
            } else {
                mu
            };
            let y = if r.reverse_y {
                f64::from(r.sensor_height) - 1.0 - mv
            } else {
                mv
            };
            (x, y)
        }
    }
}

fn to_frame(r: Option<&Readout>, x: f64, y: f64) -> (f64, f64) {
    match r {
        None => (x, y),
        Some(r) => {
            let mu = if r.reverse_x {
                f64::from(r.sensor_width) - 1.0 - x
            } else {
                x
            };
            let mv = if r.reverse_y {
                f64::from(r.sensor_height) - 1.0 - y
            } else {
                y
            };
            (mu - f64::from(r.offset_x), mv - f64::from(r.offset_y))
        }
    }
}

impl Engine {
    /// Camera → levelled frame.
    fn disc_rotation(&self, tilt: Option<Tilt>) -> Matrix3<f64> {
        match tilt.filter(|t| !t.is_level()) {
            Some(t) => levelling_rotation(self.cfg.sensor.mount_yaw_offset_deg, t),
            None => Matrix3::identity(),
        }
    }

    /// Pixel of a levelled-frame direction on the full sensor, and the pixels per radian of
    /// bearing and of elevation there.
    fn disc_pixel(
        &self,
        rt: &Matrix3<f64>,
        bearing: f64,
        elevation: f64,
    ) -> Option<((f64, f64), f64, f64)> {
        let lens = &self.cfg.sensor.lens;
        let p = lens.project(&(rt * sun_direction(bearing, elevation)))?;
        let e = 1e-4;
        let pb = lens.project(&(rt * sun_direction(bearing + e, elevation)))?;
        let pe = lens.project(&(rt * sun_direction(bearing, elevation + e)))?;
        let d = |a: (f64, f64)| (a.0 - p.0).hypot(a.1 - p.1) / e;
        Some((p, d(pb), d(pe)))
    }

    /// Looks for the disc where `pred` puts the sun.
    pub(super) fn look_for_sun_disc(
        &mut self,
        frame: &RawFrame<'_>,
        pred: &SunPrediction,
    ) -> (SunDiscReport, Option<DiscDirection>) {
        let cfg = self.cfg.sun_disc;
        if !cfg.enabled {
            return (SunDiscReport::without(SunDiscStatus::Disabled, None), None);
        }
        if pred.elevation < -SUN_RADIUS_RAD {
            return (
                SunDiscReport::without(
                    SunDiscStatus::NotVisible,
                    Some(SunDiscReason::BelowHorizon),
                ),
                None,
            );
        }
        let r = self.disc_rotation(pred.tilt);
        let rt = r.transpose();
        let readout = self.cfg.sensor.readout;
        let window = (WINDOW_DEG + pred.elevation_uncertainty_deg).to_radians();
        let mut windows = [DiscWindow {
            u: f64::NAN,
            v: f64::NAN,
            half_size_px: 0.0,
        }; 2];
        let mut scale = 0.0f64;
        let (fw, fh) = (f64::from(frame.width()), f64::from(frame.height()));
        for (k, &chi) in pred.chis.iter().enumerate() {
            let Some((p, pb, pe)) = self.disc_pixel(&rt, bearing_from_chi(chi), pred.elevation)
            else {
                continue;
            };
            let (u, v) = to_frame(readout.as_ref(), p.0, p.1);
            let local = pb.max(pe).max(1e-9);
            let half = (window * local).max(8.0);
            if u < -half || v < -half || u > fw + half || v > fh + half {
                continue;
            }
            scale = scale.max(pe);
            windows[k] = DiscWindow {
                u,
                v,
                half_size_px: half,
            };
        }
        if windows.iter().all(|w| !w.u.is_finite()) {
            return (
                SunDiscReport::without(
                    SunDiscStatus::NotVisible,
                    Some(SunDiscReason::OutsideImage),
                ),
                None,
            );
        }
        let limits = DiscLimits {
            max_core_px: (MAX_CORE_DEG.to_radians() * scale).max(4.0),
            // The disc is 0.53° wide; pixels are counted whole.
            min_core_px: 0.9 * 2.0 * SUN_RADIUS_RAD * scale,
            ..DiscLimits::default()
        };
        let fix = match find_sun_disc(frame, &windows, &limits, &mut self.disc_scratch) {
            DiscSearch::Found(f) => f,
            DiscSearch::NotFound => {
                return (
                    SunDiscReport::without(
                        SunDiscStatus::NotVisible,
                        Some(SunDiscReason::NothingSaturated),
                    ),
                    None,
                )
            }
            DiscSearch::Rejected(why) => {
                return (
                    SunDiscReport::without(
                        SunDiscStatus::Rejected,
                        Some(SunDiscReason::Detector(why)),
                    ),
                    None,
                )
            }
        };
        let (x, y) = to_sensor(readout.as_ref(), fix.u, fix.v);
        let Ok(d_c) = self.cfg.sensor.lens.unproject(x, y) else {
            return (
                SunDiscReport::without(SunDiscStatus::Rejected, Some(SunDiscReason::NoDirection)),
                None,
            );
        };
        let d_l: Vector3<f64> = r * d_c;
        let chi = d_l.y.atan2(d_l.x);
        let bearing = bearing_from_chi(chi);
        let elevation = d_l.z.clamp(-1.0, 1.0).asin();
        let Some((_, pb, pe)) = self.disc_pixel(&rt, bearing, elevation) else {
            return (
                SunDiscReport::without(SunDiscStatus::Rejected, Some(SunDiscReason::NoDirection)),
                None,
            );
        };
        let per_px = (1.0 / pb.max(1e-9)).to_degrees();
        let dir = DiscDirection {
            bearing_deg: wrap_360(bearing.to_degrees() - self.cfg.sensor.mount_yaw_offset_deg),
            bearing_std_deg: cfg.sigma_px * per_px,
            elevation_deg: elevation.to_degrees(),
            elevation_std_deg: cfg.sigma_px * (1.0 / pe.max(1e-9)).to_degrees(),
        };
        let report = SunDiscReport {
            status: SunDiscStatus::Used,
            reason: None,
            pixel: Some([x, y]),
            bearing_deg: Some(dir.bearing_deg),
            bearing_std_deg: Some(dir.bearing_std_deg),
            elevation_deg: Some(dir.elevation_deg),
            elevation_std_deg: Some(dir.elevation_std_deg),
            heading_deg_per_px: Some(per_px),
        };
        (report, Some(dir))
    }

    /// Settles the half-turn with the disc, cross-checks and fuses it into `out`. `best` is
    /// the fit's parameters and `alt_chi` its half-turn partner's χ.
    pub(super) fn use_sun_disc(
        &mut self,
        out: &mut HeadingSolution,
        disc: &DiscDirection,
        sun: Option<&SunAngles>,
        best: &Params,
        alt_chi: f64,
        tilted: bool,
    ) {
        let (Some(pol), Some(pol_alt)) = (out.sun_bearing_deg, out.sun_bearing_alt_deg) else {
            return;
        };
        let sp = out.heading_std_deg.unwrap_or(90.0).min(90.0);
        let sd = disc.bearing_std_deg;
        let gate = 3.0 * sp.hypot(sd);
        let diff = |a: f64| wrap_pi((disc.bearing_deg - a).to_radians()).to_degrees();
        let mut d = diff(pol);
        let reject = |out: &mut HeadingSolution, why: SunDiscReason| {
            out.sun_disc.status = SunDiscStatus::Rejected;
            out.sun_disc.reason = Some(why);
            if out.error.is_none() {
                out.error = Some(SolveFailure::SunDisc {
                    detail: why.to_string(),
                });
            }
        };
        if d.abs() > gate {
            let d_alt = diff(pol_alt);
            if d_alt.abs() > gate {
                reject(
                    out,
                    SunDiscReason::Bearing {
                        disc_deg: disc.bearing_deg,
                        fit_deg: pol,
                        alt_deg: pol_alt,
                        off_deg: d.abs().min(d_alt.abs()),
                        limit_deg: gate,
                    },
                );
                return;
            }
            // The disc stands on the other half of the sky: the half-turn alternative is
            // the heading, and the next frame tracks from it.
            std::mem::swap(&mut out.sun_bearing_deg, &mut out.sun_bearing_alt_deg);
            std::mem::swap(&mut out.heading_deg, &mut out.heading_alt_deg);
            if self.prior.is_some() {
                self.prior = Some(Params {
                    chi: alt_chi,
                    ..*best
                });
            }
            d = d_alt;
        }
        if let Some(s) = sun {
            let tol = 3.0 * disc.elevation_std_deg + if tilted { TILT_ALLOWANCE_DEG } else { 0.0 };
            let de = disc.elevation_deg - s.elevation_deg;
            if de.abs() > tol {
                reject(
                    out,
                    SunDiscReason::Elevation {
                        disc_deg: disc.elevation_deg,
                        expected_deg: s.elevation_deg,
                        off_deg: de.abs(),
                        limit_deg: tol,
                    },
                );
                return;
            }
        }
        let Some(base) = out.sun_bearing_deg else {
            return;
        };
        let w = sp * sp / (sp * sp + sd * sd);
        let fused = wrap_360(base + w * d);
        out.sun_bearing_deg = Some(fused);
        out.heading_std_deg = Some(1.0 / (1.0 / (sp * sp) + 1.0 / (sd * sd)).sqrt());
        if let Some(s) = sun {
            out.heading_deg = Some(wrap_360(s.azimuth_deg - fused));
        }
        out.ambiguity_resolved = true;
    }
}

/// The sun's angular radius, radians: a sun this far below the horizon still shows its upper
/// limb.
const SUN_RADIUS_RAD: f64 = 0.2665 * std::f64::consts::PI / 180.0;
