//! The calibration maps `calibrate --report-dir` writes: the seven AOP-relevant combinations
//! of the per-unit parameters ([`AopCombinations`]) across the sensor with colour bars, the
//! per-unit AOP residual before and after, and a histogram of each with the bounds that the
//! paper's Sec. IV-C parameter bounds imply.

use super::aop::{bar_ticks, vertical_bar};
use super::canvas::{both, tick, Drawing, Raster, FONT};
use super::sky::{self, Colormap, Reduce, SkyGrid};
use super::{FigureError, Rendered};
use crate::calibration::fit::unit_fit::{AopCombinations, UnitFit};
use crate::calibration::ErrorBounds;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// Titles and units of the seven combinations, in [`AopCombinations::to_array`] order.
pub const TITLES: [&str; 7] = [
    "mean polarizer angle error (°)",
    "pair rotation ¼[(Δα0+Δα90)−(Δα45+Δα135)] (°)",
    "gain ratio ln(g0/g90)",
    "gain ratio ln(g45/g135)",
    "polarized-gain balance ½ln(p45·p135/(p0·p90))",
    "offset difference (δ0−δ90)/2ḡ (full scale)",
    "offset difference (δ45−δ135)/2ḡ (full scale)",
];

/// The unit of each combination, for the histograms' axes.
pub const UNITS: [&str; 7] = [
    "°",
    "°",
    "ln ratio",
    "ln ratio",
    "ln ratio",
    "full scale",
    "full scale",
];

/// The residual maps' titles.
pub const RESIDUAL_TITLES: [&str; 2] = [
    "AOP residual before, nominal parameters (°)",
    "AOP residual after calibration (°)",
];

/// The largest |combination| that parameters inside `b` can give, in
/// [`AopCombinations::to_array`] order.
pub fn combination_bounds(b: &ErrorBounds) -> [f64; 7] {
    let dev = b.alpha_dev.to_degrees();
    let g = ((b.lambda.1 * b.beta.1) / (b.lambda.0 * b.beta.0)).ln();
    let p = ((b.lambda.1 * b.beta.1 * b.eta.1) / (b.lambda.0 * b.beta.0 * b.eta.0)).ln();
    let off = (b.delta.1 - b.delta.0) / (2.0 * b.lambda.0 * b.beta.0);
    [dev, dev, g, g, p, off, off]
}

/// The per-unit results of a calibration, laid out on the sensor.
#[derive(Debug, Clone)]
pub struct CalibrationMaps {
    /// Grid width (unit columns from the leftmost calibrated unit to the rightmost).
    pub width: usize,
    /// Grid height.
    pub height: usize,
    /// Sensor unit (row, col) of grid cell (0, 0).
    pub origin: (u32, u32),
    /// The seven combinations, then the residual before and after, per cell (NaN: no fit).
    pub layers: [Vec<f32>; 9],
    /// The combinations' bounds ([`combination_bounds`]).
    pub bounds: [f64; 7],
    /// Units with a fit.
    pub fitted: usize,
}

impl CalibrationMaps {
    /// The maps of `fits` (one per unit of `units`, sensor (row, col)) with bounds `b`.
    pub fn new(
        units: &[(u32, u32)],
        fits: &[Option<UnitFit>],
        b: &ErrorBounds,
    ) -> Result<Self, FigureError> {
        let data = |reason: String| FigureError::Data {
            figure: "calibration maps",
            reason,
        };
        if units.len() != fits.len() {
            return Err(data(format!(
                "{} units but {} fits",
                units.len(),
                fits.len()
            )));
        }
        let fitted: Vec<((u32, u32), &UnitFit)> = units
            .iter()
            .zip(fits)
            .filter_map(|(u, f)| f.as_ref().map(|f| (*u, f)))
            .collect();
        if fitted.is_empty() {
            return Err(data("no unit was calibrated".into()));
        }
        let r0 = fitted.iter().map(|(u, _)| u.0).min().unwrap_or(0);
        let r1 = fitted.iter().map(|(u, _)| u.0).max().unwrap_or(0);
        let c0 = fitted.iter().map(|(u, _)| u.1).min().unwrap_or(0);
        let c1 = fitted.iter().map(|(u, _)| u.1).max().unwrap_or(0);
        let (width, height) = ((c1 - c0 + 1) as usize, (r1 - r0 + 1) as usize);
        let mut layers: [Vec<f32>; 9] = std::array::from_fn(|_| vec![f32::NAN; width * height]);
        for ((r, c), f) in &fitted {
            let cell = (r - r0) as usize * width + (c - c0) as usize;
            let v = AopCombinations::of(&f.errors).to_array();
            for k in 0..7 {
                layers[k][cell] = v[k] as f32;
            }
            layers[7][cell] = f.rms_before_deg as f32;
            layers[8][cell] = f.rms_after_deg as f32;
        }
        Ok(Self {
            width,
            height,
            origin: (r0, c0),
            layers,
            bounds: combination_bounds(b),
            fitted: fitted.len(),
        })
    }

    fn finite(&self, k: usize) -> Vec<f64> {
        self.layers[k]
            .iter()
            .filter(|v| v.is_finite())
            .map(|v| f64::from(*v))
            .collect()
    }

    /// The colour range of layer `k`: ±(a round number above 99 % of |values|) for the
    /// combinations, [0, that of the residual before] for both residual maps.
    pub fn range(&self, k: usize) -> (f64, f64) {
        let p99 = |k: usize| {
            let mut a: Vec<f64> = self.finite(k).iter().map(|v| v.abs()).collect();
            a.sort_by(f64::total_cmp);
            let p = a
                .get(((a.len().max(1) - 1) as f64 * 0.99).round() as usize)
                .copied()
                .unwrap_or(0.0);
            // Nearly every unit at nominal: the few that are not set the range.
            nice_ceil(if p > 1e-12 {
                p
            } else {
                a.last().copied().unwrap_or(0.0)
            })
        };
        if k < 7 {
            let r = p99(k);
            (-r, r)
        } else {
            (0.0, p99(7).max(p99(8)))
        }
    }

    /// The maps figure.
    pub fn maps(&self) -> Result<Rendered, FigureError> {
        let d = MapsDrawing { m: self };
        both(&d, MAPS_SIZE, &d.rasters()?)
    }

    /// The histograms figure.
    pub fn histograms(&self) -> Result<Rendered, FigureError> {
        both(&Histograms { m: self }, HIST_SIZE, &[])
    }
}

/// The smallest of 1, 2, 2.5, 5 times a power of ten at or above `v` (> 0), 1e-6 for 0.
pub fn nice_ceil(v: f64) -> f64 {
    if v.is_nan() || v <= 1e-6 {
        return 1e-6;
    }
    let mag = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|c| *c >= v * (1.0 - 1e-12))
        .unwrap_or(10.0 * mag)
}

/// Size of the maps figure: three columns and rows of 560 × 500 cells and a title.
pub const MAPS_SIZE: (u32, u32) = (3 * CELL_W, 70 + 3 * CELL_H);
/// Size of the histograms figure.
pub const HIST_SIZE: (u32, u32) = (3 * CELL_W, 70 + 3 * 420);
const CELL_W: u32 = 600;
const CELL_H: u32 = 500;
const IMG: u32 = 400;
const BAR_W: u32 = 24;

/// A figure's title line.
fn title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    text: String,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.draw(&Text::new(
        text,
        (20, 20),
        (FONT, 22).into_font().color(&BLACK),
    ))
}

struct MapsDrawing<'a> {
    m: &'a CalibrationMaps,
}

impl MapsDrawing<'_> {
    fn cell(k: usize) -> (i32, i32) {
        (
            (k % 3) as i32 * CELL_W as i32,
            70 + (k / 3) as i32 * CELL_H as i32,
        )
    }

    fn map(&self, k: usize) -> Colormap {
        let (lo, hi) = self.m.range(k);
        if k < 7 {
            Colormap::Diverging { range: hi }
        } else {
            Colormap::Sequential { lo, hi }
        }
    }

    fn size(&self) -> (u32, u32) {
        sky::fit(self.m.width, self.m.height, IMG, IMG)
    }

    fn rasters(&self) -> Result<Vec<Raster>, FigureError> {
        let size = self.size();
        let mut out = Vec::new();
        for k in 0..9 {
            let (x, y) = Self::cell(k);
            let grid = SkyGrid {
                width: self.m.width,
                height: self.m.height,
                values: &self.m.layers[k],
            };
            let img =
                sky::render(&grid, &self.map(k), Reduce::Extreme, size, None).map_err(|e| {
                    FigureError::Data {
                        figure: "calibration maps",
                        reason: e.to_string(),
                    }
                })?;
            out.push(Raster {
                at: (x + 30, y + 50),
                image: img,
            });
            let (lo, hi) = self.m.range(k);
            out.push(Raster {
                at: (x + 30 + size.0 as i32 + 20, y + 50),
                image: vertical_bar(&self.map(k), lo, hi, BAR_W, size.1),
            });
        }
        Ok(out)
    }
}

impl Drawing for MapsDrawing<'_> {
    const NAME: &'static str = "calibration maps";

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        title(
            root,
            format!(
                "Per-unit calibration across the sensor: {} units, unit rows {}–{}, columns {}–{} (grey: not calibrated; reduced images show each block's extreme unit)",
                self.m.fitted,
                self.m.origin.0,
                self.m.origin.0 as usize + self.m.height - 1,
                self.m.origin.1,
                self.m.origin.1 as usize + self.m.width - 1
            ),
        )?;
        let size = self.size();
        let title_style = (FONT, 19).into_font().color(&BLACK);
        for k in 0..9 {
            let (x, y) = Self::cell(k);
            let t = if k < 7 {
                TITLES[k]
            } else {
                RESIDUAL_TITLES[k - 7]
            };
            root.draw(&Text::new(
                t.to_string(),
                (x + 30, y + 18),
                title_style.clone(),
            ))?;
            let (lo, hi) = self.m.range(k);
            let ticks: Vec<(f64, String)> = (0..=4)
                .map(|i| {
                    let v = lo + (hi - lo) * f64::from(i) / 4.0;
                    (v, tick(&v))
                })
                .collect();
            bar_ticks(
                root,
                (x + 30 + size.0 as i32 + 20, y + 50),
                (BAR_W, size.1),
                &ticks,
                (lo, hi),
            )?;
            root.draw(&Rectangle::new(
                [
                    (x + 30, y + 50),
                    (x + 30 + size.0 as i32, y + 50 + size.1 as i32),
                ],
                BLACK.stroke_width(1),
            ))?;
        }
        Ok(())
    }
}

struct Histograms<'a> {
    m: &'a CalibrationMaps,
}

/// The legend entries of the residual histogram.
pub const RESIDUAL_LEGEND: [&str; 2] = ["before (nominal parameters)", "after calibration"];
/// The label of the bounds' lines.
pub const BOUND_LABEL: &str = "bound implied by Sec. IV-C";

fn counts(v: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<u32> {
    let mut c = vec![0u32; bins];
    for x in v {
        let t = ((x - lo) / (hi - lo) * bins as f64).floor();
        if t >= 0.0 && t < bins as f64 {
            c[t as usize] += 1;
        } else if (*x - hi).abs() < 1e-12 {
            c[bins - 1] += 1;
        }
    }
    c
}

impl Drawing for Histograms<'_> {
    const NAME: &'static str = "calibration histograms";

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        title(
            root,
            format!(
                "Distribution of the per-unit calibration over {} units (dashed: the largest value the parameter bounds allow)",
                self.m.fitted
            ),
        )?;
        let area = root.margin(70, 0, 0, 0);
        let cells = area.split_evenly((3, 3));
        let bins = 40;
        let blue = RGBColor(0, 114, 178);
        let vermillion = RGBColor(213, 94, 0);
        for (k, cell) in cells.iter().enumerate() {
            if k < 7 {
                let v = self.m.finite(k);
                let b = self.m.bounds[k];
                let (_, r) = self.m.range(k);
                let x = r.max(b) * 1.1;
                let c = counts(&v, -x, x, bins);
                let top = f64::from(c.iter().copied().max().unwrap_or(0).max(1)) * 1.15;
                let mut chart = ChartBuilder::on(cell)
                    .caption(TITLES[k], (FONT, 19))
                    .margin(12)
                    .x_label_area_size(40)
                    .y_label_area_size(60)
                    .build_cartesian_2d(-x..x, 0.0..top)?;
                chart
                    .configure_mesh()
                    .disable_x_mesh()
                    .light_line_style(RGBColor(235, 235, 235))
                    .x_desc(UNITS[k])
                    .y_desc("number of units")
                    .label_style((FONT, 16))
                    .axis_desc_style((FONT, 17))
                    .x_labels(7)
                    .x_label_formatter(&tick)
                    .y_label_formatter(&|v| format!("{v:.0}"))
                    .draw()?;
                let w = 2.0 * x / bins as f64;
                chart.draw_series(c.iter().enumerate().filter(|(_, n)| **n > 0).map(
                    |(i, n)| {
                        let x0 = -x + i as f64 * w;
                        Rectangle::new([(x0, 0.0), (x0 + w, f64::from(*n))], blue.mix(0.8).filled())
                    },
                ))?;
                for s in [-b, b] {
                    chart.draw_series(DashedLineSeries::new(
                        [(s, 0.0), (s, top)],
                        8,
                        5,
                        vermillion.stroke_width(2),
                    ))?;
                }
                chart.draw_series(std::iter::once(Text::new(
                    format!("{BOUND_LABEL}: ±{}", tick(&b)),
                    (0.0, top * 0.99),
                    (FONT, 15)
                        .into_font()
                        .color(&vermillion)
                        .pos(Pos::new(HPos::Center, VPos::Top)),
                )))?;
            } else if k == 7 {
                let before = self.m.finite(7);
                let after = self.m.finite(8);
                let (_, hi) = self.m.range(7);
                let cb = counts(&before, 0.0, hi, bins);
                let ca = counts(&after, 0.0, hi, bins);
                let top = f64::from(cb.iter().chain(&ca).copied().max().unwrap_or(0).max(1)) * 1.15;
                let mut chart = ChartBuilder::on(cell)
                    .caption("per-unit AOP residual (°)", (FONT, 19))
                    .margin(12)
                    .x_label_area_size(40)
                    .y_label_area_size(60)
                    .build_cartesian_2d(0.0..hi, 0.0..top)?;
                chart
                    .configure_mesh()
                    .disable_x_mesh()
                    .light_line_style(RGBColor(235, 235, 235))
                    .x_desc("°")
                    .y_desc("number of units")
                    .label_style((FONT, 16))
                    .axis_desc_style((FONT, 17))
                    .x_label_formatter(&tick)
                    .y_label_formatter(&|v| format!("{v:.0}"))
                    .draw()?;
                let w = hi / bins as f64;
                for (c, color, label) in [
                    (&cb, vermillion, RESIDUAL_LEGEND[0]),
                    (&ca, blue, RESIDUAL_LEGEND[1]),
                ] {
                    chart
                        .draw_series(c.iter().enumerate().filter(|(_, n)| **n > 0).map(
                            |(i, n)| {
                                let x0 = i as f64 * w;
                                Rectangle::new(
                                    [(x0, 0.0), (x0 + w, f64::from(*n))],
                                    color.mix(0.55).filled(),
                                )
                            },
                        ))?
                        .label(label)
                        .legend(move |(x, y)| {
                            Rectangle::new([(x, y - 6), (x + 16, y + 6)], color.mix(0.55).filled())
                        });
                }
                chart
                    .configure_series_labels()
                    .label_font((FONT, 16))
                    .background_style(WHITE.mix(0.9))
                    .border_style(BLACK)
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::UnitErrors;
    use crate::figures::canvas::svg_texts;

    #[test]
    fn bounds_follow_from_the_parameter_bounds() {
        let b = combination_bounds(&ErrorBounds::PAPER);
        assert!((b[0] - 5.0).abs() < 1e-12 && (b[1] - 5.0).abs() < 1e-12);
        assert!((b[2] - (0.605f64 / 0.405).ln()).abs() < 1e-12);
        assert!((b[4] - (0.6655f64 / 0.3645).ln()).abs() < 1e-12);
        assert!((b[5] - 0.2 / 0.81).abs() < 1e-12);
        // Parameters at the bounds reach them.
        let mut e = UnitErrors::NOMINAL;
        e.alpha = std::array::from_fn(|k| crate::calibration::NOMINAL_ALPHA[k] + 5f64.to_radians());
        assert!((AopCombinations::of(&e).mean_angle_deg - b[0]).abs() < 1e-9);
        let mut e = UnitErrors::NOMINAL;
        e.lambda = [1.1, 1.0, 0.9, 1.0];
        e.beta = [0.55, 0.5, 0.45, 0.5];
        assert!((AopCombinations::of(&e).gain_ratio_0_90 - b[2]).abs() < 1e-12);
        assert_eq!(nice_ceil(0.37), 0.5);
        assert_eq!(nice_ceil(2.0), 2.0);
        assert_eq!(nice_ceil(0.011), 0.02);
        assert_eq!(nice_ceil(0.0), 1e-6);
    }

    fn fit(e: UnitErrors, before: f64, after: f64) -> Option<UnitFit> {
        Some(UnitFit {
            errors: e,
            rms_before_deg: before,
            rms_after_deg: after,
            n: 30,
            iterations: 5,
            at_bound: 0,
        })
    }

    #[test]
    fn maps_place_units_and_label_their_bars() {
        // A 20 × 10 block of units at sensor rows 5–14, columns 100–119, one unit left out and
        // one with a rotated polarizer.
        let mut units = Vec::new();
        let mut fits = Vec::new();
        for r in 5..15u32 {
            for c in 100..120u32 {
                units.push((r, c));
                let mut e = UnitErrors::NOMINAL;
                if (r, c) == (7, 103) {
                    e.alpha = std::array::from_fn(|k| {
                        crate::calibration::NOMINAL_ALPHA[k] + 2f64.to_radians()
                    });
                }
                fits.push(if (r, c) == (5, 100) {
                    None
                } else {
                    fit(e, 1.0 + f64::from(c - 100) * 0.1, 0.1)
                });
            }
        }
        let m = CalibrationMaps::new(&units, &fits, &ErrorBounds::PAPER).unwrap();
        assert_eq!(
            (m.width, m.height, m.origin, m.fitted),
            (20, 10, (5, 100), 199)
        );
        assert!(m.layers[0][0].is_nan());
        assert!((m.layers[0][2 * 20 + 3] - 2.0).abs() < 1e-5);
        assert_eq!(m.layers[0][2 * 20 + 4], 0.0);
        assert_eq!(m.range(0), (-2.0, 2.0));
        assert_eq!(m.range(7), (0.0, 5.0));
        let r = m.maps().unwrap();
        assert_eq!(r.png.dimensions(), MAPS_SIZE);
        let texts = svg_texts(&r.svg);
        // Each map's title, then its colour bar's five labels: the mean angle from −2° to 2°,
        // the residuals before and after from 0 to 5°.
        for (k, t) in TITLES.iter().chain(&RESIDUAL_TITLES).enumerate() {
            let at = texts
                .iter()
                .position(|x| x == t)
                .unwrap_or_else(|| panic!("{t}"));
            let bar = &texts[at + 1..at + 6];
            match k {
                0 => assert_eq!(bar, ["-2", "-1", "0", "1", "2"]),
                7 | 8 => assert_eq!(bar, ["0", "1.25", "2.5", "3.75", "5"]),
                _ => assert_eq!(bar.len(), 5),
            }
        }
        assert_eq!(r.svg.matches("<image ").count(), 18);
        let h = m.histograms().unwrap();
        assert_eq!(h.png.dimensions(), HIST_SIZE);
        let texts = svg_texts(&h.svg);
        for t in RESIDUAL_LEGEND {
            assert_eq!(texts.iter().filter(|x| *x == t).count(), 1, "{t}");
        }
        let bounds: Vec<&String> = texts
            .iter()
            .filter(|t| t.starts_with(BOUND_LABEL))
            .collect();
        assert_eq!(bounds.len(), 7);
        assert_eq!(bounds[0], &format!("{BOUND_LABEL}: ±5"));
        assert_eq!(bounds[5], &format!("{BOUND_LABEL}: ±0.2469"));
        assert!(texts.contains(&TITLES[6].to_string()));
        assert!(CalibrationMaps::new(&units, &fits[1..], &ErrorBounds::PAPER).is_err());
        assert!(CalibrationMaps::new(&units[..1], &fits[..1], &ErrorBounds::PAPER).is_err());
    }
}
