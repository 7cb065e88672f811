//! Evaluation (the paper's Sec. IV): the similarity coefficient of each sky model (Table II),
//! the heading error STD per model and FOV (Table III, eq. 27) and before and after a field
//! calibration (Table IV), with the data of the pictures a person would rather look at (drawn
//! by [`crate::figures`]).
//!
//! [`Evaluator`] takes frames with their reference one at a time and runs one engine per model,
//! FOV and calibration; [`Evaluation`] holds the tables. No I/O happens here.

pub mod relative;
pub mod tables;

pub use relative::{relative_error, RelativeError, RelativeEvaluator, RelativeSeries};
pub use tables::{AopFigure, Evaluation, Evaluator, EvaluatorConfig, HeadingSeries};

fn wrapped(errors: &[Option<f64>]) -> Vec<f64> {
    errors
        .iter()
        .flatten()
        .map(|v| crate::geometry::angles::wrap_180(*v))
        .collect()
}

/// The mean heading error (degrees, circular, so that errors around ±180° do not cancel) over
/// the frames that have a heading; `None` when none has one. A constant bias — a calibration
/// made with a wrong reference, a time offset — shows here and not in the STD.
pub fn heading_error_mean(errors: &[Option<f64>]) -> Option<f64> {
    let e = wrapped(errors);
    if e.is_empty() {
        return None;
    }
    let (s, c) = e.iter().fold((0.0, 0.0), |(s, c), v| {
        let (a, b) = v.to_radians().sin_cos();
        (s + a, c + b)
    });
    Some(s.atan2(c).to_degrees())
}

/// The RMS heading error (degrees, wrapped to ±180°) over the frames that have a heading: mean
/// and spread together; `None` when none has one.
pub fn heading_error_rms(errors: &[Option<f64>]) -> Option<f64> {
    let e = wrapped(errors);
    if e.is_empty() {
        return None;
    }
    Some((e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt())
}

/// The heading error STD of eq. (27): the standard deviation of the heading errors (degrees,
/// wrapped to ±180°) about their mean, over the frames that have a heading; `None` when none
/// has one.
pub fn heading_error_std(errors: &[Option<f64>]) -> Option<f64> {
    let e = wrapped(errors);
    let mean = heading_error_mean(errors)?;
    let var = e
        .iter()
        .map(|v| crate::geometry::angles::wrap_180(v - mean).powi(2))
        .sum::<f64>()
        / e.len() as f64;
    Some(var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn std_removes_the_mean_and_wraps() {
        let e = [Some(1.0), Some(3.0), None, Some(2.0)];
        let s = heading_error_std(&e).unwrap();
        assert!((s - (2.0f64 / 3.0).sqrt()).abs() < 1e-12, "{s}");
        let w = [Some(179.0), Some(-179.0)];
        assert!((heading_error_std(&w).unwrap() - 1.0).abs() < 1e-9);
        assert!(heading_error_std(&[None]).is_none());
        // A constant bias: STD zero, mean and RMS the bias.
        let b = [Some(-4.93), Some(-4.93), Some(-4.93)];
        assert!(heading_error_std(&b).unwrap() < 1e-9);
        assert!((heading_error_mean(&b).unwrap() + 4.93).abs() < 1e-9);
        assert!((heading_error_rms(&b).unwrap() - 4.93).abs() < 1e-9);
        assert!((heading_error_mean(&e).unwrap() - 2.0).abs() < 1e-3);
        let rms = ((1.0f64 + 9.0 + 4.0) / 3.0).sqrt();
        assert!((heading_error_rms(&e).unwrap() - rms).abs() < 1e-12);
        assert!((heading_error_mean(&w).unwrap().abs() - 180.0).abs() < 1e-9);
        assert!(heading_error_rms(&[None]).is_none() && heading_error_mean(&[]).is_none());
    }
}
