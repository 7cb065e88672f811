//! The heading error figure: error against frame (with ±σ bands where the solver reports σ)
//! and against the sun's azimuth relative to the vehicle, one series per model and
//! calibration, with each series' mean, STD and RMS in the legend.

use super::canvas::{both, tick, Drawing, FONT};
use super::{FigureError, Rendered, OKABE_ITO};
use plotters::coord::Shift;
use plotters::prelude::*;

/// One series of the figure.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    /// Legend label (model and calibration).
    pub label: String,
    /// Heading error per frame, degrees; None: no heading.
    pub errors: &'a [Option<f64>],
    /// The solver's 1-σ heading uncertainty per frame, degrees; None: not reported.
    pub sigma: &'a [Option<f64>],
    /// Mean error, degrees.
    pub mean_deg: Option<f64>,
    /// STD of eq. (27), degrees.
    pub std_deg: Option<f64>,
    /// RMS error, degrees.
    pub rms_deg: Option<f64>,
}

impl Series<'_> {
    fn has_data(&self) -> bool {
        self.errors.iter().any(Option::is_some)
    }

    /// The legend entry: label, mean, STD and RMS.
    pub fn legend(&self) -> String {
        let f = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}°"));
        format!(
            "{}: mean {}, STD {}, RMS {}",
            self.label,
            f(self.mean_deg),
            f(self.std_deg),
            f(self.rms_deg)
        )
    }
}

/// What the figure shows.
#[derive(Debug, Clone)]
pub struct HeadingErrorFigure<'a> {
    /// Title line (the FOV, the input).
    pub title: String,
    /// The series; those without any heading are neither drawn nor in the legend.
    pub series: Vec<Series<'a>>,
    /// The sun's azimuth relative to the vehicle (clockwise from forward) per frame, degrees.
    pub sun_bearing_deg: &'a [f64],
    /// The error axis is clipped at ±this, degrees.
    pub clip_deg: f64,
}

/// Axis titles, as drawn.
pub const FRAME_AXIS: &str = "frame";
/// The error axis title.
pub const ERROR_AXIS: &str = "heading error (°)";
/// The bearing axis title.
pub const BEARING_AXIS: &str = "sun azimuth relative to the vehicle (°, clockwise from forward)";

const WIDTH: u32 = 1600;
const CHART_HEIGHT: u32 = 480;
const LEGEND_ROW: u32 = 30;

impl HeadingErrorFigure<'_> {
    fn drawn(&self) -> Vec<(usize, &Series<'_>)> {
        self.series
            .iter()
            .filter(|s| s.has_data())
            .enumerate()
            .collect()
    }

    /// The size of the figure, pixels: 1600 wide, two 480-pixel charts, the title and one
    /// legend row per series with data.
    pub fn size(&self) -> (u32, u32) {
        let rows = self.drawn().len().max(1) as u32;
        (WIDTH, 60 + 2 * CHART_HEIGHT + 30 + rows * LEGEND_ROW)
    }

    /// The symmetric error range: the largest |error| (with its σ) plus a margin, at most the
    /// clip, at least 0.05°.
    fn y_range(&self) -> f64 {
        let mut m: f64 = 0.0;
        for (_, s) in self.drawn() {
            for (k, e) in s.errors.iter().enumerate() {
                if let Some(e) = e {
                    let sig = s.sigma.get(k).copied().flatten().unwrap_or(0.0);
                    if (e.abs() + sig).is_finite() {
                        m = m.max(e.abs() + sig);
                    }
                }
            }
        }
        (m * 1.1).clamp(0.05, self.clip_deg.max(0.05))
    }

    /// Renders the figure.
    pub fn render(&self) -> Result<Rendered, FigureError> {
        both(self, self.size(), &[])
    }
}

/// The colour and dash of the `k`-th drawn series: the palette's colours, dashed from the
/// eighth series on.
pub fn style(k: usize) -> (RGBColor, bool) {
    // Blue, vermillion, bluish green, reddish purple, orange, sky blue, yellow (the palest last).
    let order = [4, 5, 2, 6, 0, 1, 3];
    let c = OKABE_ITO[order[k % order.len()]];
    (RGBColor(c[0], c[1], c[2]), k >= order.len())
}

type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The grid, ticks and axis titles of either chart.
fn mesh<DB: DrawingBackend, X>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    x_desc: &str,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    X: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210))
        .x_desc(x_desc)
        .y_desc(ERROR_AXIS)
        .label_style((FONT, 20).into_font())
        .axis_desc_style((FONT, 22).into_font())
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&tick)
        .draw()
}

fn dashed<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    pts: &[(f64, f64)],
    style: ShapeStyle,
    dash: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    if dash {
        chart.draw_series(DashedLineSeries::new(pts.iter().copied(), 10, 6, style))?;
    } else {
        chart.draw_series(LineSeries::new(pts.iter().copied(), style))?;
    }
    Ok(())
}

impl Drawing for HeadingErrorFigure<'_> {
    const NAME: &'static str = "heading error";

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let (w, _) = self.size();
        let drawn = self.drawn();
        let ymax = self.y_range();
        let clamp = |v: f64| v.clamp(-ymax, ymax);
        let n = drawn
            .iter()
            .map(|(_, s)| s.errors.len())
            .max()
            .unwrap_or(0)
            .max(2);
        root.draw(&Text::new(
            self.title.clone(),
            (20, 16),
            (FONT, 26).into_font().color(&BLACK),
        ))?;
        let top = root.margin(60, 0, 0, 0);
        let (by_frame, rest) = top.split_vertically(CHART_HEIGHT);
        let (by_bearing, legend) = rest.split_vertically(CHART_HEIGHT);

        // Against frame: lines broken where a frame has no heading, ±σ bands beneath.
        let mut chart = ChartBuilder::on(&by_frame)
            .margin_left(20)
            .margin_right(30)
            .margin_top(10)
            .x_label_area_size(60)
            .y_label_area_size(90)
            .build_cartesian_2d(0.0..(n - 1) as f64, -ymax..ymax)?;
        mesh(&mut chart, FRAME_AXIS)?;
        for &(k, s) in &drawn {
            let (color, _) = style(k);
            let mut run: Vec<(f64, f64, f64)> = Vec::new();
            let flush = |run: &mut Vec<(f64, f64, f64)>,
                         chart: &mut Chart<'_, DB>|
             -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
                if run.len() > 1 {
                    let mut poly: Vec<(f64, f64)> =
                        run.iter().map(|&(x, e, sg)| (x, clamp(e + sg))).collect();
                    poly.extend(run.iter().rev().map(|&(x, e, sg)| (x, clamp(e - sg))));
                    chart.draw_series(std::iter::once(Polygon::new(
                        poly,
                        color.mix(0.18).filled(),
                    )))?;
                }
                run.clear();
                Ok(())
            };
            for (i, e) in s.errors.iter().enumerate() {
                match (e, s.sigma.get(i).copied().flatten()) {
                    (Some(e), Some(sg)) if sg.is_finite() => run.push((i as f64, *e, sg)),
                    _ => flush(&mut run, &mut chart)?,
                }
            }
            flush(&mut run, &mut chart)?;
        }
        chart.draw_series(LineSeries::new(
            [(0.0, 0.0), ((n - 1) as f64, 0.0)],
            BLACK.stroke_width(1),
        ))?;
        // Earlier series drawn wider, so that one hidden under a later one still shows.
        let width = |k: usize| 2 + (drawn.len() - 1 - k).min(3) as u32;
        for &(k, s) in &drawn {
            let (color, dash) = style(k);
            let line = color.stroke_width(width(k));
            let mut piece = Vec::new();
            for (i, e) in s.errors.iter().enumerate() {
                match e {
                    Some(e) => piece.push((i as f64, clamp(*e))),
                    None => {
                        if piece.len() == 1 {
                            chart.draw_series(std::iter::once(Circle::new(
                                piece[0],
                                3,
                                color.filled(),
                            )))?;
                        }
                        dashed(&mut chart, &piece, line, dash)?;
                        piece.clear();
                    }
                }
            }
            if piece.len() == 1 {
                chart.draw_series(std::iter::once(Circle::new(piece[0], 3, color.filled())))?;
            }
            dashed(&mut chart, &piece, line, dash)?;
        }

        // Against the sun's bearing: points with their ±σ.
        let mut chart = ChartBuilder::on(&by_bearing)
            .margin_left(20)
            .margin_right(30)
            .margin_top(10)
            .x_label_area_size(60)
            .y_label_area_size(90)
            .build_cartesian_2d((0.0..360.0).step(30.0), -ymax..ymax)?;
        mesh(&mut chart, BEARING_AXIS)?;
        chart.draw_series(LineSeries::new(
            [(0.0, 0.0), (360.0, 0.0)],
            BLACK.stroke_width(1),
        ))?;
        for &(k, s) in &drawn {
            let (color, dash) = style(k);
            for (i, e) in s.errors.iter().enumerate() {
                let (Some(e), Some(b)) = (e, self.sun_bearing_deg.get(i)) else {
                    continue;
                };
                let b = b.rem_euclid(360.0);
                if let Some(sg) = s.sigma.get(i).copied().flatten().filter(|v| v.is_finite()) {
                    chart.draw_series(LineSeries::new(
                        [(b, clamp(e - sg)), (b, clamp(e + sg))],
                        color.mix(0.5).stroke_width(1),
                    ))?;
                }
                let p = (b, clamp(*e));
                if dash {
                    chart.draw_series(std::iter::once(Circle::new(p, 4, color.stroke_width(2))))?;
                } else {
                    chart.draw_series(std::iter::once(Circle::new(p, 4, color.filled())))?;
                }
            }
        }

        // The legend, shared by both charts: only the series with data.
        let text = (FONT, 20).into_font().color(&BLACK);
        legend.draw(&Text::new(
            "shaded / bars: ±1σ reported by the solver; black line: zero error".to_string(),
            (110, 4),
            (FONT, 18).into_font().color(&RGBColor(80, 80, 80)),
        ))?;
        for (row, &(k, s)) in drawn.iter().enumerate() {
            let y = 34 + row as i32 * LEGEND_ROW as i32;
            let (color, dash) = style(k);
            let seg = if dash {
                vec![(110, y + 10), (122, y + 10), (130, y + 10), (142, y + 10)]
            } else {
                vec![(110, y + 10), (150, y + 10)]
            };
            if dash {
                legend.draw(&PathElement::new(seg[..2].to_vec(), color.stroke_width(3)))?;
                legend.draw(&PathElement::new(seg[2..].to_vec(), color.stroke_width(3)))?;
            } else {
                legend.draw(&PathElement::new(seg, color.stroke_width(3)))?;
            }
            legend.draw(&Text::new(s.legend(), (165, y), text.clone()))?;
        }
        if drawn.is_empty() {
            legend.draw(&Text::new(
                "no series has a heading".to_string(),
                (110, 34),
                text,
            ))?;
        }
        let _ = w;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::svg_texts;

    fn count(texts: &[String], t: &str) -> usize {
        texts.iter().filter(|x| *x == t).count()
    }

    fn series<'a>(label: &str, e: &'a [Option<f64>]) -> Series<'a> {
        Series {
            label: label.into(),
            errors: e,
            sigma: &[],
            mean_deg: crate::evaluate::heading_error_mean(e),
            std_deg: crate::evaluate::heading_error_std(e),
            rms_deg: crate::evaluate::heading_error_rms(e),
        }
    }

    #[test]
    fn the_figure_has_its_axes_and_a_legend_entry_per_series_with_data() {
        let a: Vec<Option<f64>> = (0..40)
            .map(|i| Some(0.3 * (f64::from(i) * 0.4).sin()))
            .collect();
        let sa: Vec<Option<f64>> = (0..40).map(|i| (i % 3 != 0).then_some(0.05)).collect();
        let b: Vec<Option<f64>> = (0..40).map(|i| (i != 7).then_some(-0.1)).collect();
        let none = vec![None; 40];
        let bearing: Vec<f64> = (0..40).map(|i| f64::from(i) * 9.0).collect();
        let mut first = series("improved-berry, field", &a);
        first.sigma = &sa;
        let fig = HeadingErrorFigure {
            title: "Heading error, FOV 88°".into(),
            series: vec![
                first,
                series("berry, uncalibrated", &none),
                series("rayleigh, uncalibrated", &b),
            ],
            sun_bearing_deg: &bearing,
            clip_deg: 30.0,
        };
        let r = fig.render().unwrap();
        assert_eq!(r.png.dimensions(), (1600, 60 + 960 + 30 + 2 * 30));
        assert_eq!(fig.size(), r.png.dimensions());
        let svg = &r.svg;
        assert!(svg.contains(r#"width="1600""#));
        let texts = svg_texts(svg);
        assert_eq!(count(&texts, FRAME_AXIS), 1);
        assert_eq!(count(&texts, BEARING_AXIS), 1);
        assert_eq!(count(&texts, ERROR_AXIS), 2);
        // Exactly the two series with data, with their statistics.
        let legend: Vec<&String> = texts.iter().filter(|t| t.contains(": mean ")).collect();
        let first = &fig.series[0];
        assert_eq!(
            legend,
            [
                &format!(
                    "improved-berry, field: mean {:.3}°, STD {:.3}°, RMS {:.3}°",
                    first.mean_deg.unwrap(),
                    first.std_deg.unwrap(),
                    first.rms_deg.unwrap()
                ),
                &"rayleigh, uncalibrated: mean -0.100°, STD 0.000°, RMS 0.100°".to_string()
            ]
        );
        assert!(!texts
            .iter()
            .any(|t| t.contains("berry, uncalibrated") && !t.starts_with("rayleigh")));
        // Tick labels of both axes: frames 0–39 and bearings 0–360°.
        assert!(texts.iter().any(|t| t == "330") && texts.iter().any(|t| t == "35"));
        assert!(texts.iter().any(|t| t == "0") && !texts.iter().any(|t| t == "-0.0" || t == "-0"));

        // The σ band is there (a translucent polygon) for the series with σ only.
        let (blue, _) = style(0);
        let fill = format!(
            "opacity=\"0.18\" fill=\"#{:02X}{:02X}{:02X}\"",
            blue.0, blue.1, blue.2
        );
        assert!(svg.contains(&fill), "no σ band");
        let (second, _) = style(1);
        let other = format!(
            "opacity=\"0.18\" fill=\"#{:02X}{:02X}{:02X}\"",
            second.0, second.1, second.2
        );
        assert!(!svg.contains(&other));
        // Both series' colours appear in the bitmap; no series is black, the zero line's colour.
        for k in 0..2 {
            let (c, _) = style(k);
            assert!(
                r.png.pixels().filter(|p| p.0 == [c.0, c.1, c.2]).count() > 200,
                "{k}"
            );
        }
        for k in 0..14 {
            let (c, _) = style(k);
            assert_ne!((c.0, c.1, c.2), (0, 0, 0));
        }
        // No data at all: still a figure, saying so.
        let empty = HeadingErrorFigure {
            series: vec![series("berry", &none)],
            ..fig.clone()
        };
        let r = empty.render().unwrap();
        assert!(svg_texts(&r.svg).contains(&"no series has a heading".to_string()));
        assert!(!svg_texts(&r.svg).iter().any(|t| t.contains(": mean ")));
    }
}
