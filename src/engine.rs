//! The heading engine: one raw frame in, one heading solution out.
//!
//! `Engine::process` runs measure → (level) → fit → half-turn choice → heading. It keeps the last
//! good fit to start the next frame's refinement (tracking) and falls back to a cold global
//! search when there is none or the tracked fit is lost. Its buffers are allocated at
//! construction; a tracked frame allocates nothing.

use crate::calibration::Calibration;
use crate::geometry::angles::{wrap_360, wrap_pi};
use crate::geometry::coordinates::bearing_from_chi;
use crate::geometry::sun::{sun_position, SunAngles};
use crate::measure::{self, GeometryError, Measurement, Rejections, UnitGeometry};
use crate::pixel::RawFrame;
use crate::sky::{ModelField, SunPos};
use crate::solver::{self, Fit, Params};
use std::f64::consts::PI;

mod config;
mod half_turn;
mod solution;
mod sun_disc;

pub use sun_disc::{SunDiscConfig, SunDiscReason, SunDiscReport, SunDiscStatus};

pub use config::{EngineConfig, FrameContext, IntegrityConfig, TrackingConfig};
use half_turn::frame_lit_fraction;
pub use half_turn::{sun_side, SunSide};
use solution::usable_fraction;
pub use solution::{HeadingSolution, SolveFailure, SolveMode, UNDETERMINED_STD_DEG};

/// Errors of building an engine.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The geometry could not be built.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}
/// Largest RMS residual of a tracked start (before the DOP mask) from which the refinement
/// is tried, degrees: a sky with an unrelated AOP everywhere has 45°.
const TRACK_GIVE_UP_MAX_DEG: f64 = 40.0;

/// The heading engine.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: EngineConfig,
    geom: UnitGeometry,
    meas: Measurement,
    prior: Option<Params>,
    /// RMS residual of the previous fit over every unit its frame measured, before the DOP
    /// mask took thick cloud out, degrees.
    prior_rms_deg: f64,
    /// χ change per frame between the last two tracked fits: the next start is extrapolated
    /// by it.
    turn: f64,
    /// Frames since the prior's own frame (1: the previous frame).
    prior_age: usize,
    /// Frames since a cold search that found nothing, while the track is lost (None: no such
    /// search since the last fit).
    cold_failed_ago: Option<usize>,
    /// Buffers of the sun disc search.
    disc_scratch: crate::measure::sun_disc::DiscScratch,
}

impl Engine {
    /// Builds the unit table and buffers. `calibration` corrects the sensor; None is ideal.
    pub fn new(cfg: EngineConfig, calibration: Option<&Calibration>) -> Result<Self, EngineError> {
        let s = &cfg.sensor;
        let geom = UnitGeometry::build_masked(
            &s.lens,
            s.width,
            s.height,
            cfg.fov_deg,
            calibration,
            s.readout.as_ref(),
            cfg.static_mask.as_deref(),
        )?;
        // The measurement in two halves where there is a second core: most of a tracked frame's
        // time (see the README's speed section).
        let meas =
            Measurement::with_helper(geom.len(), crate::parallel::Helper::for_this_machine());
        Ok(Self {
            cfg,
            geom,
            meas,
            prior: None,
            prior_rms_deg: 90.0,
            turn: 0.0,
            prior_age: 0,
            cold_failed_ago: None,
            disc_scratch: Default::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EngineConfig {
        &self.cfg
    }

    /// Number of units in the FOV.
    pub fn units_in_fov(&self) -> usize {
        self.geom.len()
    }

    /// Forgets the previous frames: the next frame is solved cold.
    pub fn reset_tracking(&mut self) {
        self.prior = None;
        self.cold_failed_ago = None;
    }

    /// Whether the next frame will be refined from a prior.
    pub fn is_tracking(&self) -> bool {
        self.prior.is_some()
    }

    /// The measurement of the last processed frame.
    pub fn last_measurement(&self) -> &Measurement {
        &self.meas
    }

    /// The units the engine measures: their sensor positions, view directions and
    /// corrections.
    pub fn geometry(&self) -> &UnitGeometry {
        &self.geom
    }

    /// The parameters of the last fit that explained its frame (the start of the next
    /// frame's tracking); None after a frame without one, or once tracking was reset.
    pub fn last_fit(&self) -> Option<Params> {
        self.prior
    }

    /// Solves one frame.
    pub fn process(&mut self, frame: &RawFrame<'_>, ctx: &FrameContext) -> HeadingSolution {
        // The track ages by a frame; a fit older than the longest gap is no start any more.
        self.prior_age = self.prior_age.saturating_add(1);
        if self.prior_age > self.cfg.tracking.max_gap_frames.saturating_add(1) {
            self.prior = None;
        }
        if let Some(ago) = &mut self.cold_failed_ago {
            *ago = ago.saturating_add(1);
        }
        if frame.width() != self.cfg.sensor.width || frame.height() != self.cfg.sensor.height {
            self.prior = None;
            return HeadingSolution::failed(
                SolveFailure::FrameSize {
                    width: frame.width(),
                    height: frame.height(),
                    expected_width: self.cfg.sensor.width,
                    expected_height: self.cfg.sensor.height,
                },
                0,
                Rejections::default(),
            );
        }
        measure::measure(
            frame,
            &self.geom,
            &self.cfg.sensor.layout,
            &self.cfg.filter,
            &self.cfg.noise,
            &mut self.meas,
        );
        self.meas.fit.huber = self.cfg.huber_threshold;
        measure::apply_sky_mask(&mut self.meas, &self.geom, &self.cfg.sky_mask);
        self.meas.rejected.masked = self.geom.masked;
        // A FOV that is mostly dark while the frame elsewhere is lit: the lens or the sensor
        // size does not match the frames (a dark frame is night, or a lens cap).
        let lit = 1.0 - self.meas.rejected.dark as f64 / self.geom.len().max(1) as f64;
        let need = self.cfg.integrity.min_lit_fraction;
        if lit < need && frame_lit_fraction(frame, self.cfg.filter.dark_floor) > lit + 0.2 {
            self.prior = None;
            return HeadingSolution::failed(
                SolveFailure::Geometry {
                    lit_fraction: lit,
                    required: need,
                },
                self.meas.fit.len(),
                self.meas.rejected,
            );
        }
        if let Some(tilt) = ctx.tilt.filter(|t| !t.is_level()) {
            measure::level(&mut self.meas, self.cfg.sensor.mount_yaw_offset_deg, tilt);
        }
        self.solve_measured(frame, ctx)
    }

    fn solve_measured(&mut self, frame: &RawFrame<'_>, ctx: &FrameContext) -> HeadingSolution {
        let used = self.meas.fit.len();
        let rejected = self.meas.rejected;
        let in_fov = (self.geom.len() + self.geom.masked).max(1);
        let usable = usable_fraction(used, &rejected);
        // Too little sky is a gap in the track, not its end: the prior stays the next start.
        if let Some(failure) = self.too_little_sky(used, usable) {
            return HeadingSolution::failed(failure, used, rejected);
        }
        if used < self.cfg.min_units {
            let cause = if rejected.total() == 0 {
                "the FOV holds too few units".to_string()
            } else if rejected.dark >= rejected.saturated && rejected.dark >= rejected.low_dop {
                format!("{} units too dark", rejected.dark)
            } else if rejected.saturated >= rejected.low_dop {
                format!("{} units saturated", rejected.saturated)
            } else {
                format!(
                    "{} units unpolarized (cloud, haze or occlusion)",
                    rejected.low_dop
                )
            };
            return HeadingSolution::failed(
                SolveFailure::TooFewUnits {
                    used,
                    required: self.cfg.min_units,
                    cause,
                },
                used,
                rejected,
            );
        }

        let scfg = &self.cfg.solver;
        let limit = self.cfg.max_residual_deg;
        let mut mode = SolveMode::Tracking;
        // A turning vehicle keeps turning: start where the last turn rate leads.
        let turn = self.turn;
        // A start that explains the sky far worse than the last frame's fit means the track is
        // lost: search cold at once instead of iterating from there. Both are measured before
        // the DOP mask takes thick cloud out: on a clouded sky that residual is far above the
        // limit of a solution, and says nothing against the track.
        let give_up = (3.0 * self.prior_rms_deg)
            .max(self.prior_rms_deg + 3.0)
            .min(TRACK_GIVE_UP_MAX_DEG);
        let age = self.prior_age as f64;
        let mut tracked = self.prior.and_then(|p| {
            let start = Params {
                chi: p.chi + turn * age,
                ..p
            };
            let (fit, helper) = self.meas.fit_and_helper();
            solver::refine_tracking(fit, start, scfg, scfg.max_iterations, give_up, helper).ok()
        });
        if let Some(f) = &tracked {
            if f.residual_rms_deg() > give_up {
                tracked = None;
            }
        }
        let (mut best, mut alt): (Fit, Option<Fit>) = match tracked {
            Some(f) => (f, None),
            None => {
                let interval = self.cfg.tracking.cold_search_interval_frames;
                if let Some(ago) = self.cold_failed_ago.filter(|&a| a < interval) {
                    return HeadingSolution::failed(
                        SolveFailure::Lost {
                            frames_since_search: ago,
                            interval_frames: interval,
                        },
                        used,
                        rejected,
                    );
                }
                mode = SolveMode::Cold;
                let (fit, helper) = self.meas.fit_and_helper();
                let (a, b) = solver::solve_cold(fit, scfg, helper);
                (a, Some(b))
            }
        };
        let unmasked_rms = best.residual_rms_deg();
        // Thick cloud the fit now shows to be far less polarized than the sky it placed: out,
        // and the fit again without it.
        let field = ModelField::new(
            scfg.model,
            SunPos::new(best.params.chi, best.params.beta),
            best.params.atmos,
        );
        // Rayleigh's DOP has no neutral points, unlike the sky's: its shape cannot tell cloud.
        let masked = match field.berry() {
            Some(shape) => measure::apply_polarization_mask(
                &mut self.meas,
                &self.geom,
                shape,
                &self.cfg.sky_mask,
            ),
            None => 0,
        };
        if masked > 0 {
            let used = self.meas.fit.len();
            let rejected = self.meas.rejected;
            let usable = usable_fraction(used, &rejected);
            if let Some(failure) = self.too_little_sky(used, usable) {
                return HeadingSolution::failed(failure, used, rejected);
            }
            let (fit, helper) = self.meas.fit_and_helper();
            best = solver::refine_full(fit, &best, scfg, helper);
            alt = alt.map(|b| solver::refine_full(fit, &b, scfg, helper));
        }
        let (used, rejected) = (self.meas.fit.len(), self.meas.rejected);
        let usable = usable_fraction(used, &rejected);

        // Half-turn choice from the intensity image.
        let mut side = sun_side(&self.meas, best.params.chi);
        let safe =
            |s: &SunSide| s.contrast.abs() >= self.cfg.ambiguity_min_contrast && s.t.abs() >= 5.0;
        if side.contrast < 0.0 && safe(&side) {
            if mode == SolveMode::Tracking {
                // The tracked solution sits on the dark half: search again.
                mode = SolveMode::Cold;
                let (fit, helper) = self.meas.fit_and_helper();
                let (a, b) = solver::solve_cold(fit, scfg, helper);
                best = a;
                alt = Some(b);
                side = sun_side(&self.meas, best.params.chi);
            }
            if side.contrast < 0.0 {
                if let Some(b) = alt.take() {
                    alt = Some(best);
                    let (fit, helper) = self.meas.fit_and_helper();
                    best = solver::refine_full(fit, &b, scfg, helper);
                    side = sun_side(&self.meas, best.params.chi);
                }
            }
        }
        let resolved = side.contrast > 0.0 && safe(&side);

        let rms = best.residual_rms_deg();
        if rms > limit {
            // A frame the model cannot explain does not refute the last good fit, which stays
            // the start; a cold search that found nothing waits out its interval.
            if mode == SolveMode::Cold {
                self.cold_failed_ago = Some(0);
            }
            // The search that was made, so that a log shows what a failed frame cost.
            return HeadingSolution {
                mode: Some(mode),
                iterations: best.iterations,
                ..HeadingSolution::failed(
                    SolveFailure::ResidualTooLarge {
                        residual_rms_deg: rms,
                        limit_deg: limit,
                    },
                    used,
                    rejected,
                )
            };
        }
        self.turn = match (mode, self.prior) {
            (SolveMode::Tracking, Some(p)) => {
                let t = wrap_pi(best.params.chi - p.chi) / age.max(1.0);
                if t.abs() < 10f64.to_radians() {
                    t
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        self.prior = Some(best.params);
        self.prior_age = 0;
        self.cold_failed_ago = None;
        self.prior_rms_deg = unmasked_rms;

        let similarity = best.similar as f64 / in_fov as f64;
        let yaw = self.cfg.sensor.mount_yaw_offset_deg;
        let bearing = |chi: f64| wrap_360(bearing_from_chi(chi).to_degrees() - yaw);
        let sun_bearing = bearing(best.params.chi);
        // The partner basin's own fit when it lies near the half turn, else the half turn.
        let half_turn = wrap_pi(best.params.chi + PI);
        let alt_chi = alt
            .map(|f| f.params.chi)
            .filter(|c| wrap_pi(c - half_turn).abs() < 20f64.to_radians())
            .unwrap_or(half_turn);
        let sun_bearing_alt = bearing(alt_chi);

        let mut out = HeadingSolution {
            heading_deg: None,
            heading_alt_deg: None,
            ambiguity_resolved: resolved,
            ambiguity_margin: side.contrast,
            heading_std_deg: Some(best.var_chi.sqrt().to_degrees()),
            sun_bearing_deg: Some(sun_bearing),
            sun_bearing_alt_deg: Some(sun_bearing_alt),
            sun_elevation_deg: Some(best.params.beta.to_degrees()),
            sun_elevation_std_deg: Some(best.var_beta.sqrt().to_degrees()),
            sun_azimuth_deg: None,
            sun_elevation_expected_deg: None,
            a: Some(best.params.atmos.a),
            k1: Some(best.params.atmos.k1),
            k2: Some(best.params.atmos.k2),
            residual_rms_deg: Some(rms),
            residual_chi2: Some(best.chi2),
            similarity: Some(similarity),
            units_used: used,
            units_rejected: rejected.total(),
            usable_sky_fraction: usable,
            rejected,
            mode: Some(mode),
            iterations: best.iterations,
            error: None,
            sun_disc: SunDiscReport::not_looked_for(),
        };
        let sun = match (ctx.sun, ctx.time, ctx.position) {
            (Some(s), _, _) => Some(s),
            (None, Some(t), Some(p)) => match sun_position(&t, &p, Some(Default::default())) {
                Ok(s) => Some(s),
                Err(e) => {
                    out.error = Some(SolveFailure::SunPosition {
                        message: e.to_string(),
                    });
                    None
                }
            },
            _ => None,
        };
        if let Some(s) = sun {
            out.sun_azimuth_deg = Some(s.azimuth_deg);
            out.sun_elevation_expected_deg = Some(s.elevation_deg);
            out.heading_deg = Some(wrap_360(s.azimuth_deg - sun_bearing));
            out.heading_alt_deg = Some(wrap_360(s.azimuth_deg - sun_bearing_alt));
        }
        // The sun disc, where SPA's elevation (or the fit's) and the fit's bearing put it.
        let tilted = ctx.tilt.is_some_and(|t| !t.is_level());
        let pred = sun_disc::SunPrediction {
            chis: [best.params.chi, alt_chi],
            elevation: sun.map_or(best.params.beta, |s| s.elevation_deg.to_radians()),
            elevation_uncertainty_deg: match sun {
                Some(_) => {
                    if tilted {
                        2.0
                    } else {
                        0.0
                    }
                }
                None => (3.0 * best.var_beta.sqrt().to_degrees()).min(20.0) + 15.0,
            },
            tilt: ctx.tilt,
        };
        let (report, disc) = self.look_for_sun_disc(frame, &pred);
        out.sun_disc = report;
        if let Some(d) = disc {
            self.use_sun_disc(&mut out, &d, sun.as_ref(), &best.params, alt_chi, tilted);
        }
        if out.error.is_none() {
            out.error = self.integrity(&out, sun.as_ref());
        }
        out
    }

    /// The `clouds` or `obstructed` failure of a frame with too little usable sky (fewer
    /// than `min_units` units or less than `min_usable_sky_fraction` of the FOV), told apart
    /// by why the units were lost; None when enough is left, or when the frame is simply dark
    /// (night, a lens cap: nine tenths of the FOV below the dark floor).
    fn too_little_sky(&self, used: usize, usable: f64) -> Option<SolveFailure> {
        let r = &self.meas.rejected;
        let required = self.cfg.min_usable_sky_fraction;
        if used >= self.cfg.min_units && usable >= required {
            return None;
        }
        let all = used + r.total();
        if all == 0 || r.dark * 10 >= all * 9 {
            return None;
        }
        let dim_low_dop = self.meas.low_dop_dim.min(r.low_dop);
        let obstructed = r.dark + r.masked + r.obstructed + dim_low_dop;
        let clouds = r.cloud + r.saturated + (r.low_dop - dim_low_dop);
        Some(if obstructed > clouds {
            SolveFailure::Obstructed {
                usable_sky_fraction: usable,
                required,
            }
        } else {
            SolveFailure::Clouds {
                usable_sky_fraction: usable,
                required,
            }
        })
    }

    /// The integrity checks of a solution (None: it passes).
    fn integrity(&self, out: &HeadingSolution, sun: Option<&SunAngles>) -> Option<SolveFailure> {
        let ic = &self.cfg.integrity;
        if !out
            .heading_std_deg
            .is_some_and(|s| s < UNDETERMINED_STD_DEG)
        {
            return Some(SolveFailure::Undetermined);
        }
        // Over the units the masks and the DOP floor left as sky: cloud and obstructions taken
        // out do not count against the model (the usable sky fraction answers for them).
        let r = &out.rejected;
        let lost = r.cloud + r.obstructed + r.masked + r.low_dop + r.edge;
        let similarity = out.similarity.unwrap_or(0.0)
            * (out.units_used + out.units_rejected) as f64
            / (out.units_used + out.units_rejected)
                .saturating_sub(lost)
                .max(1) as f64;
        if similarity < ic.min_similarity {
            return Some(SolveFailure::Similarity {
                similarity,
                required: ic.min_similarity,
            });
        }
        if let Some(chi2) = out.residual_chi2.filter(|c| *c > ic.max_residual_chi2) {
            return Some(SolveFailure::ResidualStructure {
                chi2,
                limit: ic.max_residual_chi2,
            });
        }
        if let (Some(s), Some(fitted), Some(std)) =
            (sun, out.sun_elevation_deg, out.sun_elevation_std_deg)
        {
            // The fit's elevation is bounded: compare with the expected one clamped the same
            // way (a sun below the lower bound is fitted at the bound).
            let (lo, hi) = self.cfg.solver.bounds.beta;
            let expected = s.elevation_deg.clamp(lo.to_degrees(), hi.to_degrees());
            let tolerance = ic.sun_elevation_tolerance_deg + 3.0 * std.min(90.0);
            if (fitted - expected).abs() > tolerance {
                return Some(SolveFailure::SunElevation {
                    fitted_deg: fitted,
                    expected_deg: s.elevation_deg,
                    tolerance_deg: tolerance,
                });
            }
        }
        None
    }
}
