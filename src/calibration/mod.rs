//! Per-unit sensor error model and its correction (DESIGN.md §4, the paper's eqs. 17–22).
//!
//! For channel k ∈ {0°, 45°, 90°, 135°} of one unit the camera reports
//! I_cmos,k = λ_k·I_p,k + δ_k with I_p,k = β_k·I·(1 + η_k·d·cos(2ψ − 2α̃_k)). Everything is
//! linear in (I, I·d·cos 2ψ, I·d·sin 2ψ), so the correction of a unit folds into one 3×4 matrix
//! F and one offset g: s̃ = F·I_cmos + g, computed once at load time.
//!
//! The calibration file is a NumPy `.npy` array of shape (N, 22), float64, one row per unit:
//! `[row, col, λ0, λ45, λ90, λ135, δ0, δ45, δ90, δ135, β0, …, η0, …, α̃0, α̃45, α̃90, α̃135]`
//! with δ in units of full scale and α̃ in radians; units not listed keep nominal values.
//!
//! [`fit`] estimates this model offline from recorded frames (`skycompass calibrate`); this
//! module applies it, frame after frame.

pub mod fit;

use crate::formats::npy;
use nalgebra::{Matrix3, Matrix3x4, Vector3};
use std::collections::HashMap;
use std::path::Path;

/// Number of columns of a calibration file row.
pub const FILE_COLUMNS: usize = 22;

/// The 20 error parameters of one unit, channels ordered 0°, 45°, 90°, 135°.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitErrors {
    /// CMOS gain λ_k.
    pub lambda: [f64; 4],
    /// CMOS offset δ_k, in units of full scale.
    pub delta: [f64; 4],
    /// Polarizer transmission β_k.
    pub beta: [f64; 4],
    /// Polarizer efficiency η_k.
    pub eta: [f64; 4],
    /// Polarizer angle α̃_k, radians.
    pub alpha: [f64; 4],
}

impl Default for UnitErrors {
    fn default() -> Self {
        Self::NOMINAL
    }
}

/// Bounds of the field calibration (Sec. IV-C of the paper).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorBounds {
    /// λ range.
    pub lambda: (f64, f64),
    /// δ range (full scale).
    pub delta: (f64, f64),
    /// β range.
    pub beta: (f64, f64),
    /// η range.
    pub eta: (f64, f64),
    /// Largest |α̃_k − nominal|, radians.
    pub alpha_dev: f64,
}

impl ErrorBounds {
    /// λ, η ∈ [0.9, 1.1]; β ∈ [0.45, 0.55]; δ ∈ [−0.1, 0.1]; α̃ within ±5°.
    pub const PAPER: ErrorBounds = ErrorBounds {
        lambda: (0.9, 1.1),
        delta: (-0.1, 0.1),
        beta: (0.45, 0.55),
        eta: (0.9, 1.1),
        alpha_dev: 5.0 * std::f64::consts::PI / 180.0,
    };
}

/// Nominal polarizer angles 0°, 45°, 90°, 135° in radians.
pub const NOMINAL_ALPHA: [f64; 4] = [
    0.0,
    std::f64::consts::FRAC_PI_4,
    std::f64::consts::FRAC_PI_2,
    3.0 * std::f64::consts::FRAC_PI_4,
];

impl UnitErrors {
    /// The ideal sensor: λ = 1, δ = 0, β = 0.5, η = 1, α̃ = nominal (the paper's eq. 29).
    pub const NOMINAL: UnitErrors = UnitErrors {
        lambda: [1.0; 4],
        delta: [0.0; 4],
        beta: [0.5; 4],
        eta: [1.0; 4],
        alpha: NOMINAL_ALPHA,
    };

    /// The parameters as the 20-vector of the paper's eq. (29): λ, δ, β, η, α̃.
    pub fn to_array(&self) -> [f64; 20] {
        let mut out = [0.0; 20];
        for (o, group) in [self.lambda, self.delta, self.beta, self.eta, self.alpha]
            .iter()
            .enumerate()
        {
            out[4 * o..4 * o + 4].copy_from_slice(group);
        }
        out
    }

    /// Inverse of [`UnitErrors::to_array`].
    pub fn from_array(a: &[f64; 20]) -> Self {
        let pick = |o: usize| [a[o], a[o + 1], a[o + 2], a[o + 3]];
        Self {
            lambda: pick(0),
            delta: pick(4),
            beta: pick(8),
            eta: pick(12),
            alpha: pick(16),
        }
    }

    /// What the camera reports (full-scale units, before quantisation and clipping) for light
    /// of intensity `i`, degree of polarization `d` and polarizer-frame angle `psi`.
    pub fn response(&self, i: f64, d: f64, psi: f64) -> [f64; 4] {
        let mut out = [0.0; 4];
        for (k, o) in out.iter_mut().enumerate() {
            let ip =
                self.beta[k] * i * (1.0 + self.eta[k] * d * (2.0 * (psi - self.alpha[k])).cos());
            *o = self.lambda[k] * ip + self.delta[k];
        }
        out
    }

    /// Checks every parameter against `bounds`, naming the first one outside.
    pub fn check(&self, bounds: &ErrorBounds) -> Result<(), String> {
        let within = |v: f64, (lo, hi): (f64, f64)| v.is_finite() && v >= lo && v <= hi;
        for k in 0..4 {
            let ch = ["0°", "45°", "90°", "135°"][k];
            let checks = [
                ("lambda", self.lambda[k], bounds.lambda),
                ("delta", self.delta[k], bounds.delta),
                ("beta", self.beta[k], bounds.beta),
                ("eta", self.eta[k], bounds.eta),
                (
                    "alpha",
                    self.alpha[k],
                    (
                        NOMINAL_ALPHA[k] - bounds.alpha_dev,
                        NOMINAL_ALPHA[k] + bounds.alpha_dev,
                    ),
                ),
            ];
            for (name, v, b) in checks {
                if !within(v, b) {
                    return Err(format!(
                        "{name} of channel {ch} = {v} is outside [{}, {}]",
                        b.0, b.1
                    ));
                }
            }
        }
        Ok(())
    }

    /// Folds the correction into s̃ = F·I_cmos + g, s̃ = (I, I·d·cos 2ψ, I·d·sin 2ψ).
    /// Fails when the polarizer matrix is singular (degenerate angles or zero transmission).
    pub fn fold(&self) -> Option<FoldedCorrection> {
        let mut h = nalgebra::Matrix4x3::<f64>::zeros();
        for k in 0..4 {
            let (s, c) = (2.0 * self.alpha[k]).sin_cos();
            h[(k, 0)] = self.beta[k];
            h[(k, 1)] = self.eta[k] * self.beta[k] * c;
            h[(k, 2)] = self.eta[k] * self.beta[k] * s;
        }
        let hth: Matrix3<f64> = h.transpose() * h;
        let inv = hth.try_inverse()?;
        let p: Matrix3x4<f64> = inv * h.transpose();
        let mut f = p;
        for k in 0..4 {
            if self.lambda[k] == 0.0 || !self.lambda[k].is_finite() {
                return None;
            }
            for r in 0..3 {
                f[(r, k)] /= self.lambda[k];
            }
        }
        let g: Vector3<f64> = -(f * nalgebra::Vector4::from(self.delta));
        Some(FoldedCorrection { f, g })
    }
}

/// One unit's folded correction s̃ = F·I + g (I in full-scale units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoldedCorrection {
    /// 3×4 matrix acting on [I0, I45, I90, I135].
    pub f: Matrix3x4<f64>,
    /// Offset.
    pub g: Vector3<f64>,
}

impl FoldedCorrection {
    /// Applies the correction, returning (s0, s1, s2) with s1 + i·s2 ∝ d·e^{2iψ_pol}.
    #[inline]
    pub fn apply(&self, i: [f64; 4]) -> [f64; 3] {
        let v = self.f * nalgebra::Vector4::from(i) + self.g;
        [v.x, v.y, v.z]
    }
}

/// The error inside an error that names the file (the calibration error names it once).
fn unwrap_file(e: npy::NpyError) -> npy::NpyError {
    match e {
        npy::NpyError::File { source, .. } => *source,
        e => e,
    }
}

/// Errors of loading or saving a calibration file.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read or written.
    #[error("calibration file {path}: {source}")]
    Npy {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: npy::NpyError,
    },
    /// The array holds no unit.
    #[error("calibration file {path}: holds no units (shape (0, 22)); leave calibration.file out for an ideal sensor")]
    Empty {
        /// The file.
        path: String,
    },
    /// No unit of the file lies on the sensor.
    #[error("calibration file {path}: none of its {units} units lies on the {width}×{height} sensor (units are 2×2 blocks of raw pixels, rows and columns from 0)")]
    OffSensor {
        /// The file.
        path: String,
        /// Units in the file.
        units: usize,
        /// Sensor width, raw pixels.
        width: u32,
        /// Sensor height, raw pixels.
        height: u32,
    },
    /// The array has the wrong shape.
    #[error("calibration file {path}: array of shape {shape:?}, expected (N, 22): row, col and the 20 error parameters")]
    Shape {
        /// The file.
        path: String,
        /// Its shape.
        shape: Vec<usize>,
    },
    /// A row is unusable.
    #[error("calibration file {path}, row {index} (unit {row}, {col}): {reason}")]
    Row {
        /// The file.
        path: String,
        /// Index of the row in the file.
        index: usize,
        /// Unit row.
        row: f64,
        /// Unit column.
        col: f64,
        /// What is wrong.
        reason: String,
    },
}

/// A per-unit calibration keyed by unit (row, col) of the full sensor.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Calibration {
    /// Error parameters of the listed units.
    pub units: HashMap<(u32, u32), UnitErrors>,
}

/// Calibration parameters further than this from nominal are refused at load (a factor of
/// two beyond the paper's bounds leaves room for real sensors while catching garbage).
const LOAD_BOUNDS: ErrorBounds = ErrorBounds {
    lambda: (0.5, 2.0),
    delta: (-0.5, 0.5),
    beta: (0.2, 0.8),
    eta: (0.5, 1.5),
    alpha_dev: 20.0 * std::f64::consts::PI / 180.0,
};

impl Calibration {
    /// Error parameters of unit (row, col), nominal if the calibration does not list it.
    pub fn get(&self, row: u32, col: u32) -> UnitErrors {
        self.units.get(&(row, col)).copied().unwrap_or_default()
    }

    /// Loads a calibration file (see the module documentation for the layout).
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let p = path.display().to_string();
        let (shape, data) = npy::read_f64_file(path).map_err(|source| CalibrationError::Npy {
            path: p.clone(),
            source: unwrap_file(source),
        })?;
        if shape.len() != 2 || shape[1] != FILE_COLUMNS {
            return Err(CalibrationError::Shape { path: p, shape });
        }
        if shape[0] == 0 {
            return Err(CalibrationError::Empty { path: p });
        }
        let mut units = HashMap::with_capacity(shape[0]);
        for (index, row) in data.chunks_exact(FILE_COLUMNS).enumerate() {
            let bad = |reason: String| CalibrationError::Row {
                path: p.clone(),
                index,
                row: row[0],
                col: row[1],
                reason,
            };
            let (r, c) = (row[0], row[1]);
            if !(r >= 0.0
                && c >= 0.0
                && r.fract() == 0.0
                && c.fract() == 0.0
                && r < 65536.0
                && c < 65536.0)
            {
                return Err(bad(
                    "unit row and column must be non-negative integers".into()
                ));
            }
            let mut a = [0.0; 20];
            a.copy_from_slice(&row[2..]);
            let e = UnitErrors::from_array(&a);
            e.check(&LOAD_BOUNDS).map_err(&bad)?;
            if e.fold().is_none() {
                return Err(bad(
                    "the polarizer parameters give a singular correction".into()
                ));
            }
            if units.insert((r as u32, c as u32), e).is_some() {
                return Err(bad("unit listed twice".into()));
            }
        }
        Ok(Self { units })
    }

    /// Writes the calibration, rows sorted by (row, col).
    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let mut keys: Vec<_> = self.units.keys().copied().collect();
        keys.sort_unstable();
        let mut data = Vec::with_capacity(keys.len() * FILE_COLUMNS);
        for (r, c) in &keys {
            data.push(*r as f64);
            data.push(*c as f64);
            data.extend_from_slice(&self.units[&(*r, *c)].to_array());
        }
        npy::write_f64_file(path, &[keys.len(), FILE_COLUMNS], &data).map_err(|source| {
            CalibrationError::Npy {
                path: path.display().to_string(),
                source: unwrap_file(source),
            }
        })
    }

    /// Checks the calibration against a `width`×`height` sensor: refused when none of its
    /// units lies on it; otherwise the number of units off the sensor (ignored).
    pub fn check_sensor(
        &self,
        path: &str,
        width: u32,
        height: u32,
    ) -> Result<usize, CalibrationError> {
        let (rows, cols) = (height / 2, width / 2);
        let off = self
            .units
            .keys()
            .filter(|(r, c)| *r >= rows || *c >= cols)
            .count();
        if off == self.units.len() {
            return Err(CalibrationError::OffSensor {
                path: path.to_owned(),
                units: self.units.len(),
                width,
                height,
            });
        }
        Ok(off)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_fold_is_the_ideal_stokes_formula() {
        let f = UnitErrors::NOMINAL.fold().unwrap();
        let expect = Matrix3x4::new(
            0.5, 0.5, 0.5, 0.5, //
            1.0, 0.0, -1.0, 0.0, //
            0.0, 1.0, 0.0, -1.0,
        );
        assert!((f.f - expect).norm() < 1e-14);
        assert!(f.g.norm() == 0.0);
    }

    #[test]
    fn folded_correction_inverts_the_error_model() {
        let e = UnitErrors {
            lambda: [1.05, 0.93, 1.08, 0.97],
            delta: [0.02, -0.05, 0.07, -0.01],
            beta: [0.46, 0.54, 0.51, 0.48],
            eta: [0.95, 1.07, 0.91, 1.02],
            alpha: [
                2f64.to_radians(),
                (45.0f64 - 3.5).to_radians(),
                (90.0f64 + 4.0).to_radians(),
                (135.0f64 - 1.0).to_radians(),
            ],
        };
        e.check(&ErrorBounds::PAPER).unwrap();
        let f = e.fold().unwrap();
        for k in 0..20 {
            let (i, d, psi) = (0.3 + 0.02 * k as f64, 0.05 * k as f64, 0.3 * k as f64 - 2.0);
            let s = f.apply(e.response(i, d, psi));
            assert!((s[0] - i).abs() < 1e-12);
            assert!((s[1] - i * d * (2.0 * psi).cos()).abs() < 1e-12);
            assert!((s[2] - i * d * (2.0 * psi).sin()).abs() < 1e-12);
        }
        // The ideal formula on the same data is off by degrees.
        let ideal = UnitErrors::NOMINAL.fold().unwrap();
        let s = ideal.apply(e.response(0.5, 0.4, 0.7));
        let err = crate::geometry::angles::wrap_axial(0.5 * s[2].atan2(s[1]) - 0.7);
        assert!(err.abs() > 1f64.to_radians(), "{err}");
    }

    #[test]
    fn bounds_check_names_the_parameter() {
        let mut e = UnitErrors::NOMINAL;
        e.eta[2] = 1.2;
        let msg = e.check(&ErrorBounds::PAPER).unwrap_err();
        assert!(msg.contains("eta of channel 90°"), "{msg}");
    }

    #[test]
    fn file_round_trip_and_refusals() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cal.npy");
        let mut cal = Calibration::default();
        let mut e = UnitErrors::NOMINAL;
        e.lambda[1] = 1.04;
        e.alpha[3] += 0.03;
        cal.units.insert((500, 600), e);
        cal.units.insert((10, 20), UnitErrors::NOMINAL);
        cal.save(&path).unwrap();
        let back = Calibration::load(&path).unwrap();
        assert_eq!(back, cal);
        assert_eq!(back.get(1, 1), UnitErrors::NOMINAL);

        npy::write_f64_file(&path, &[1, 5], &[0.0; 5]).unwrap();
        let msg = Calibration::load(&path).unwrap_err().to_string();
        assert!(msg.contains("shape [1, 5]"), "{msg}");

        let mut row = vec![3.0, 4.0];
        row.extend_from_slice(&UnitErrors::NOMINAL.to_array());
        row[2] = f64::NAN;
        npy::write_f64_file(&path, &[1, 22], &row).unwrap();
        let msg = Calibration::load(&path).unwrap_err().to_string();
        assert!(msg.contains("unit 3, 4") && msg.contains("lambda"), "{msg}");

        let msg = Calibration::load(&dir.path().join("missing.npy"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("missing.npy"), "{msg}");
    }

    #[test]
    fn empty_and_off_sensor_calibrations_are_refused_and_errors_name_the_file_once() {
        let dir = tempfile::tempdir().unwrap();
        let empty = dir.path().join("empty.npy");
        npy::write_f64_file(&empty, &[0, FILE_COLUMNS], &[]).unwrap();
        let e = Calibration::load(&empty).unwrap_err().to_string();
        assert!(e.contains("holds no units"), "{e}");

        let mut cal = Calibration::default();
        cal.units.insert((5000, 5000), UnitErrors::NOMINAL);
        cal.units.insert((6000, 10), UnitErrors::NOMINAL);
        let off = dir.path().join("off.npy");
        cal.save(&off).unwrap();
        let cal = Calibration::load(&off).unwrap();
        let e = cal
            .check_sensor("off.npy", 2448, 2048)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "calibration file off.npy: none of its 2 units lies on the 2448×2048 sensor (units \
             are 2×2 blocks of raw pixels, rows and columns from 0)"
        );
        let mut some = cal.clone();
        some.units.insert((1023, 1223), UnitErrors::NOMINAL);
        assert_eq!(some.check_sensor("x", 2448, 2048).unwrap(), 2);

        // A file that is not .npy: the path appears once.
        let bad = dir.path().join("be.npy");
        std::fs::write(&bad, b"not numpy").unwrap();
        let e = Calibration::load(&bad).unwrap_err().to_string();
        assert_eq!(e.matches("be.npy").count(), 1, "{e}");
    }
}
