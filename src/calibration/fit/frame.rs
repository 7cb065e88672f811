//! One frame of a calibration: its units read and tested, the atmosphere fitted with the sun
//! held at the frame's reference, and every unit's theoretical AOP.

use super::atmosphere::{fit_atmosphere, AtmosFit};
use super::{CalibrateConfig, FrameReference};
use crate::geometry::coordinates::{levelling_rotation, stereo, transfer_axial, C64};
use crate::measure::{Measurement, UnitGeometry};
use crate::pixel::RawFrame;
use crate::sky::{AtmosParams, ModelField, ModelKind};
use crate::solver::FitData;

/// Per-frame working buffers of [`analyse_frame`].
#[derive(Debug, Clone, Default)]
pub struct FrameAnalysis {
    /// Raw channels [I0, I45, I90, I135] per unit, scaled to 0..65535.
    pub codes: Vec<[u16; 4]>,
    /// Whether the unit is usable (not saturated, not dark, polarized).
    pub valid: Vec<bool>,
    /// Measured doubled E-vector angle e^{2iψ} per unit, camera ζ-plane (valid units).
    pub measured: Vec<C64>,
    /// Model doubled E-vector angle per unit, camera ζ-plane (zero where undefined).
    pub model: Vec<C64>,
    /// The atmosphere fitted with the sun at its reference position.
    pub atmos: Option<AtmosFit>,
    /// Usable units.
    pub valid_units: usize,
    meas: Measurement,
    /// Scratch of the brightness gradients.
    scratch: crate::measure::GradientScratch,
    /// Every unit's brightness gradient (see [`crate::measure::intensity_gradients`]).
    gradient: Vec<[f64; 2]>,
}

/// Reads one frame's units (correcting them with `geom`'s calibration when it has one), fits
/// the atmosphere of `model` with the sun held at the reference and evaluates the theoretical
/// AOP of every unit. The frame must have `geom`'s size.
pub fn analyse_frame(
    frame: &RawFrame<'_>,
    geom: &UnitGeometry,
    cfg: &CalibrateConfig,
    reference: &FrameReference,
    model: ModelKind,
    out: &mut FrameAnalysis,
) {
    measure_units(frame, geom, cfg, out);
    model_frame(geom, cfg, reference, model, out);
}

/// Reads, corrects and tests every unit of a frame; fills `codes`, `valid`, `measured` and
/// the atmosphere fit's input.
pub(super) fn measure_units(
    frame: &RawFrame<'_>,
    geom: &UnitGeometry,
    cfg: &CalibrateConfig,
    out: &mut FrameAnalysis,
) {
    let n = geom.len();
    out.codes.resize(n, [0; 4]);
    out.valid.resize(n, false);
    out.measured.resize(n, C64::new(0.0, 0.0));
    out.model.resize(n, C64::new(0.0, 0.0));
    out.meas.fit.clear();
    out.meas.bright_x.clear();
    out.meas.bright_y.clear();
    out.meas.bright_s0.clear();
    let max = frame.format().max_value();
    let scale = 1.0 / f64::from(max);
    let sign = cfg.sensor.layout.e_vector_sign;
    let floor2 = cfg.dop_floor * cfg.dop_floor;
    let atmos_floor2 = cfg.atmosphere_dop_floor.max(cfg.dop_floor).powi(2);
    let mut valid_units = 0;
    // Each channel at the unit's centre, as the engine reads it.
    crate::measure::intensity_gradients(frame, geom, max, &mut out.scratch, &mut out.gradient);
    let offsets = crate::measure::channel_offsets(&cfg.sensor.layout);
    for i in 0..n {
        let raw = cfg
            .sensor
            .layout
            .to_channels(frame.unit(geom.rows[i], geom.cols[i]));
        // A channel at the sensor's maximum, or at zero (a negative offset clipped), no longer
        // follows the linear error model.
        let saturated = raw.iter().any(|&c| c >= max || c == 0);
        let [gu, gv] = out.gradient[i];
        let mut k = 0;
        let c = raw.map(|code| {
            let v = f64::from(code) * scale - 0.5 * (gu * offsets[k][0] + gv * offsets[k][1]);
            k += 1;
            v
        });
        out.codes[i] = c.map(|v| (v * 65535.0).round().clamp(0.0, 65535.0) as u16);
        let (s0, s1, s2) = match &geom.correction {
            None => (0.5 * (c[0] + c[1] + c[2] + c[3]), c[0] - c[2], c[1] - c[3]),
            Some(corr) => {
                let f = &corr[i];
                let row = |r: usize| {
                    f64::from(f[4 * r]) * c[0]
                        + f64::from(f[4 * r + 1]) * c[1]
                        + f64::from(f[4 * r + 2]) * c[2]
                        + f64::from(f[4 * r + 3]) * c[3]
                        + f64::from(f[12 + r])
                };
                (row(0), row(1), row(2))
            }
        };
        let pol2 = s1 * s1 + s2 * s2;
        let ok = !saturated && s0 >= cfg.dark_floor && pol2 > 0.0 && pol2 >= floor2 * s0 * s0;
        out.valid[i] = ok;
        if ok {
            let inv = 1.0 / pol2.sqrt();
            let mut m = C64::new(s1 * inv, sign * s2 * inv);
            if let Some(t) = &geom.image_to_zeta {
                m *= t[i];
            }
            out.measured[i] = m;
            if pol2 >= atmos_floor2 * s0 * s0 {
                let z = geom.zeta[i];
                out.meas.fit.push(z.re, z.im, m.re, m.im);
            }
            valid_units += 1;
        }
    }
    out.valid_units = valid_units;
}

/// The atmosphere fit and theoretical AOP of a frame whose measurement (`out.meas.fit`, camera
/// frame) is in place.
fn model_frame(
    geom: &UnitGeometry,
    cfg: &CalibrateConfig,
    reference: &FrameReference,
    model: ModelKind,
    out: &mut FrameAnalysis,
) {
    let data = atmosphere_data(cfg, reference, &mut out.meas);
    let sun = reference.sun_levelled(cfg.sensor.mount_yaw_offset_deg);
    let fit = fit_atmosphere(
        &data,
        sun,
        model,
        &cfg.atmos_bounds,
        cfg.start_atmos,
        cfg.k_prior_weight,
        30,
    );
    out.atmos = Some(fit);
    model_aop(geom, cfg, reference, model, fit.atmos, &mut out.model);
}

/// The measurement levelled (when tilted) and subsampled for the atmosphere fit.
pub(super) fn atmosphere_data(
    cfg: &CalibrateConfig,
    reference: &FrameReference,
    meas: &mut Measurement,
) -> FitData {
    if !reference.tilt.is_level() {
        crate::measure::level(meas, cfg.sensor.mount_yaw_offset_deg, reference.tilt);
    }
    if meas.fit.len() > cfg.atmosphere_units {
        meas.fit.subsample(cfg.atmosphere_units)
    } else {
        meas.fit.clone()
    }
}

/// What the theoretical AOP of one frame needs, computed once per frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct FrameModel {
    field: ModelField,
    tilted: bool,
    r: nalgebra::Matrix3<f64>,
}

impl FrameModel {
    pub(super) fn new(
        cfg: &CalibrateConfig,
        reference: &FrameReference,
        model: ModelKind,
        atmos: AtmosParams,
    ) -> Self {
        let sun = reference.sun_levelled(cfg.sensor.mount_yaw_offset_deg);
        Self {
            field: ModelField::new(model, sun, atmos),
            tilted: !reference.tilt.is_level(),
            r: levelling_rotation(cfg.sensor.mount_yaw_offset_deg, reference.tilt),
        }
    }

    /// The theoretical doubled AOP of unit `i` (camera ζ-plane; zero where undefined).
    #[inline]
    fn at(&self, geom: &UnitGeometry, i: usize) -> C64 {
        let zero = C64::new(0.0, 0.0);
        let d_c = geom.dirs[i];
        let (d_l, z_l) = if self.tilted {
            let d = self.r * d_c;
            match stereo(&d) {
                Some(z) => (d, z),
                None => return zero,
            }
        } else {
            (d_c, geom.zeta[i])
        };
        let w = self.field.at(&d_l, z_l);
        let norm = w.norm();
        if !norm.is_finite() || norm <= 1e-12 {
            return zero;
        }
        let m_l = w / norm;
        if self.tilted {
            match transfer_axial(&self.r.transpose(), &d_l, m_l) {
                Some((_, m)) => m,
                None => zero,
            }
        } else {
            m_l
        }
    }

    /// The theoretical doubled polarizer-frame AOP 2ψ_pol of unit `i` (NaN where undefined).
    #[inline]
    pub(super) fn target(&self, geom: &UnitGeometry, i: usize, sign: f64) -> f32 {
        self.target_f64(geom, i, sign) as f32
    }

    /// [`FrameModel::target`] in full precision (for derivatives by differences).
    #[inline]
    pub(super) fn target_f64(&self, geom: &UnitGeometry, i: usize, sign: f64) -> f64 {
        let m = self.at(geom, i);
        if m.norm_sqr() <= 0.0 {
            return f64::NAN;
        }
        // ζ-plane → image angles → the polarizer frame of the raw channels.
        let m_img = match &geom.image_to_zeta {
            Some(t) => m * t[i].conj(),
            None => m,
        };
        (sign * m_img.im).atan2(m_img.re)
    }
}

/// The theoretical doubled AOP of every unit (camera ζ-plane; zero where undefined).
fn model_aop(
    geom: &UnitGeometry,
    cfg: &CalibrateConfig,
    reference: &FrameReference,
    model: ModelKind,
    atmos: AtmosParams,
    out: &mut Vec<C64>,
) {
    let fm = FrameModel::new(cfg, reference, model, atmos);
    out.clear();
    out.extend((0..geom.len()).map(|i| fm.at(geom, i)));
}
