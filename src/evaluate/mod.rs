//! Evaluation (the paper's Sec. IV): the similarity coefficient of each sky model (Table II),
//! the heading error STD per model and FOV (Table III, eq. 27) and before and after a field
//! calibration (Table IV), with the pictures a person would rather look at ([`plots`]).
//!
//! [`Evaluator`] takes frames with their reference one at a time and runs one engine per model,
//! FOV and calibration; [`Evaluation`] holds the tables. No I/O happens here.

pub mod plots;
pub mod tables;

pub use tables::{Evaluation, Evaluator, EvaluatorConfig, HeadingSeries};

/// The heading error STD of eq. (27): the standard deviation of the heading errors (degrees,
/// wrapped to ±180°) about their mean, over the frames that have a heading; `None` when none
/// has one.
pub fn heading_error_std(errors: &[Option<f64>]) -> Option<f64> {
    let e: Vec<f64> = errors
        .iter()
        .flatten()
        .map(|v| crate::angles::wrap_180(*v))
        .collect();
    if e.is_empty() {
        return None;
    }
    // The mean of an angle: circular, so that errors around ±180° do not cancel.
    let (s, c) = e.iter().fold((0.0, 0.0), |(s, c), v| {
        let (a, b) = v.to_radians().sin_cos();
        (s + a, c + b)
    });
    let mean = s.atan2(c).to_degrees();
    let var = e
        .iter()
        .map(|v| crate::angles::wrap_180(v - mean).powi(2))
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
    }
}
