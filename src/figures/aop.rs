//! The paper's Fig. 6: measured AOP, model AOP and their residual side by side over the unit
//! grid, with the sky's geometry overlaid, a colour wheel for the AOP and a colour bar for the
//! residual, and a caption naming the frame, its time, the model, the calibration, the heading
//! and its error.

use super::canvas::{both, Drawing, Raster, FONT};
use super::sky::{self, Colormap, Reduce, SkyGrid, SUN_COLOR};
use super::{FigureError, Rendered};
use crate::evaluate::AopFigure;
use image::RgbImage;
use plotters::coord::Shift;
use plotters::prelude::*;

const PANEL: u32 = 500;
const GAP: i32 = 36;
const TOP: i32 = 130;
const WHEEL: u32 = 170;
const BAR_W: u32 = 28;

/// The residual colour bar's title.
pub const RESIDUAL_BAR: &str = "model − measured AOP (°)";
/// The colour wheel's title.
pub const WHEEL_TITLE: &str = "AOP (°), ζ-plane";

/// The residual's colour range: the smallest of 1°, 2°, 5°, 10°, 15°, 30°, 45°, 90° that holds
/// 99 % of the residuals.
pub fn residual_range(residuals: &[f32]) -> f64 {
    let mut a: Vec<f32> = residuals
        .iter()
        .filter(|v| v.is_finite())
        .map(|v| v.abs())
        .collect();
    if a.is_empty() {
        return 15.0;
    }
    a.sort_by(f32::total_cmp);
    let p99 = f64::from(a[((a.len() - 1) as f64 * 0.99).round() as usize]);
    [1.0, 2.0, 5.0, 10.0, 15.0, 30.0, 45.0]
        .into_iter()
        .find(|r| p99 <= *r)
        .unwrap_or(90.0)
}

/// Fig. 6 of one frame.
pub struct AopPicture<'a> {
    fig: &'a AopFigure,
    residual: Vec<f32>,
    range: f64,
    panel: (u32, u32),
}

impl<'a> AopPicture<'a> {
    /// The picture of `fig`.
    pub fn new(fig: &'a AopFigure) -> Result<Self, FigureError> {
        let n = fig.width * fig.height;
        if n == 0 || fig.measured.len() != n || fig.modelled.len() != n {
            return Err(FigureError::Data {
                figure: "AOP",
                reason: format!(
                    "frame {}: a {}×{} grid with {} measured and {} model values",
                    fig.frame,
                    fig.width,
                    fig.height,
                    fig.measured.len(),
                    fig.modelled.len()
                ),
            });
        }
        let residual: Vec<f32> = fig
            .measured
            .iter()
            .zip(&fig.modelled)
            .map(|(m, s)| {
                if m.is_finite() && s.is_finite() {
                    crate::geometry::angles::wrap_axial_deg(f64::from(s - m)) as f32
                } else {
                    f32::NAN
                }
            })
            .collect();
        let range = residual_range(&residual);
        Ok(Self {
            fig,
            residual,
            range,
            panel: sky::fit(fig.width, fig.height, PANEL, PANEL),
        })
    }

    /// The figure's size: 1910 × 760 pixels.
    pub fn size(&self) -> (u32, u32) {
        let w = 3 * PANEL + WHEEL + 90 + 6 * GAP as u32;
        (w, TOP as u32 + PANEL + 130)
    }

    fn x(&self, panel: usize) -> i32 {
        // Measured, model, [wheel], residual, [bar].
        let p = PANEL as i32 + GAP;
        match panel {
            0 => GAP,
            1 => GAP + p,
            _ => GAP + 2 * p + WHEEL as i32 + GAP,
        }
    }

    fn rasters(&self) -> Result<Vec<Raster>, FigureError> {
        let f = self.fig;
        let grid = |values| SkyGrid {
            width: f.width,
            height: f.height,
            values,
        };
        let e = |e: sky::SkyImageError| FigureError::Data {
            figure: "AOP",
            reason: e.to_string(),
        };
        let o = Some(&f.overlays);
        let dy = (PANEL - self.panel.1) as i32 / 2;
        let dx = (PANEL - self.panel.0) as i32 / 2;
        let residual_map = Colormap::Diverging { range: self.range };
        let layers = [
            (&f.measured, Colormap::Aop),
            (&f.modelled, Colormap::Aop),
            (&self.residual, residual_map),
        ];
        let mut out = Vec::new();
        for (p, (values, map)) in layers.into_iter().enumerate() {
            out.push(Raster {
                at: (self.x(p) + dx, TOP + dy),
                image: sky::render(&grid(values), &map, Reduce::Nearest, self.panel, o)
                    .map_err(e)?,
            });
        }
        out.push(Raster {
            at: self.wheel_origin(),
            image: wheel(WHEEL),
        });
        out.push(Raster {
            at: self.bar_origin(),
            image: vertical_bar(&residual_map, -self.range, self.range, BAR_W, PANEL - 40),
        });
        Ok(out)
    }

    fn wheel_origin(&self) -> (i32, i32) {
        (
            self.x(1) + PANEL as i32 + GAP,
            TOP + (PANEL - WHEEL) as i32 / 2,
        )
    }

    fn bar_origin(&self) -> (i32, i32) {
        (self.x(2) + PANEL as i32 + 24, TOP + 20)
    }

    /// Renders the figure.
    pub fn render(&self) -> Result<Rendered, FigureError> {
        both(self, self.size(), &self.rasters()?)
    }

    /// The caption's two lines.
    pub fn caption(&self) -> [String; 2] {
        let f = self.fig;
        let time = f
            .time
            .as_deref()
            .map_or_else(String::new, |t| format!(", {t}"));
        let cal = match &f.calibration {
            Some(c) => format!("calibration “{c}”"),
            None => "uncalibrated".to_string(),
        };
        let solved = match (f.measured_heading_deg, f.heading_error_deg) {
            (Some(h), Some(e)) => format!("measured heading {h:.2}° (error {e:+.3}°)"),
            _ => "no heading solved".to_string(),
        };
        [
            format!("Frame {}{time}: {} model, {cal}", f.frame, f.model.name()),
            format!(
                "reference heading {:.2}°, {solved}, FOV {:.1}°",
                f.heading_deg, f.fov_deg
            ),
        ]
    }
}

/// A ring showing the axial colormap: direction φ on the image (clockwise from +x, as the
/// ζ-plane's angles run with the image's y axis down) has the colour of AOP φ.
fn wheel(size: u32) -> RgbImage {
    let c = f64::from(size) / 2.0;
    RgbImage::from_fn(size, size, |x, y| {
        let (dx, dy) = (f64::from(x) + 0.5 - c, f64::from(y) + 0.5 - c);
        let r = dx.hypot(dy) / c;
        if (0.55..=0.98).contains(&r) {
            image::Rgb(Colormap::Aop.color(dy.atan2(dx).to_degrees()))
        } else {
            image::Rgb([255, 255, 255])
        }
    })
}

/// A vertical colour bar, `lo` at the bottom.
pub(crate) fn vertical_bar(map: &Colormap, lo: f64, hi: f64, w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |_, y| {
        let t = 1.0 - (f64::from(y) + 0.5) / f64::from(h);
        image::Rgb(map.color(lo + t * (hi - lo)))
    })
}

/// Tick labels of a colour bar from `lo` to `hi`, at `y` positions of a bar of height `h`.
pub(crate) fn bar_ticks<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    (w, h): (u32, u32),
    ticks: &[(f64, String)],
    (lo, hi): (f64, f64),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.draw(&Rectangle::new(
        [at, (at.0 + w as i32, at.1 + h as i32)],
        BLACK.stroke_width(1),
    ))?;
    let style = (FONT, 18).into_font().color(&BLACK);
    for (v, label) in ticks {
        let t = (v - lo) / (hi - lo);
        let y = at.1 + ((1.0 - t) * f64::from(h)).round() as i32;
        let x = at.0 + w as i32;
        root.draw(&PathElement::new(
            vec![(x, y), (x + 6, y)],
            BLACK.stroke_width(1),
        ))?;
        root.draw(&Text::new(label.clone(), (x + 9, y - 9), style.clone()))?;
    }
    Ok(())
}

impl Drawing for AopPicture<'_> {
    const NAME: &'static str = "AOP";

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let [l1, l2] = self.caption();
        root.draw(&Text::new(
            l1,
            (GAP, 14),
            (FONT, 28).into_font().color(&BLACK),
        ))?;
        root.draw(&Text::new(
            l2,
            (GAP, 52),
            (FONT, 22).into_font().color(&RGBColor(40, 40, 40)),
        ))?;
        let title = (FONT, 22).into_font().color(&BLACK);
        let cal = self.fig.calibration.as_deref().map_or_else(
            || "uncalibrated".to_string(),
            |c| format!("calibrated: {c}"),
        );
        let titles = [
            format!("Measured AOP ({cal})"),
            format!("Model AOP ({}, fitted atmosphere)", self.fig.model.name()),
            "Residual: model − measured".to_string(),
        ];
        for (p, t) in titles.iter().enumerate() {
            root.draw(&Text::new(t.clone(), (self.x(p), TOP - 32), title.clone()))?;
        }
        // The wheel's angles.
        let (wx, wy) = self.wheel_origin();
        let c = (wx + WHEEL as i32 / 2, wy + WHEEL as i32 / 2);
        root.draw(&Text::new(
            WHEEL_TITLE.to_string(),
            (wx - 4, wy - 58),
            (FONT, 20).into_font().color(&BLACK),
        ))?;
        root.draw(&Text::new(
            "period 180°".to_string(),
            (wx + 24, wy - 34),
            (FONT, 18).into_font().color(&RGBColor(80, 80, 80)),
        ))?;
        let small = (FONT, 18).into_font().color(&BLACK);
        let r = f64::from(WHEEL) / 2.0 + 6.0;
        for (deg, label, dx, dy) in [
            (0.0, "0°", 2, -9),
            (45.0, "45°", 0, -4),
            (90.0, "±90°", -20, 0),
            (-45.0, "−45°", 0, -16),
        ] {
            let a: f64 = f64::to_radians(deg);
            let p = (
                c.0 + (r * a.cos()).round() as i32 + dx,
                c.1 + (r * a.sin()).round() as i32 + dy,
            );
            root.draw(&Text::new(label.to_string(), p, small.clone()))?;
        }
        // The residual's colour bar.
        let at = self.bar_origin();
        let h = PANEL - 40;
        let ticks: Vec<(f64, String)> = [-1.0, -0.5, 0.0, 0.5, 1.0]
            .iter()
            .map(|t| {
                let v = t * self.range;
                let s = if v == 0.0 {
                    "0".to_string()
                } else {
                    format!("{v:+}")
                };
                (v, s)
            })
            .collect();
        bar_ticks(root, at, (BAR_W, h), &ticks, (-self.range, self.range))?;
        root.draw(&Text::new(
            RESIDUAL_BAR.to_string(),
            (at.0 - 120, at.1 + h as i32 + 14),
            (FONT, 18).into_font().color(&BLACK),
        ))?;
        // What the overlays are.
        let y = TOP + PANEL as i32 + 28;
        let x0 = GAP;
        let note = (FONT, 19).into_font().color(&BLACK);
        root.draw(&PathElement::new(
            vec![(x0, y + 10), (x0 + 36, y + 10)],
            BLACK.stroke_width(2),
        ))?;
        root.draw(&Text::new(
            "FOV circle".to_string(),
            (x0 + 44, y),
            note.clone(),
        ))?;
        let x1 = x0 + 170;
        for k in 0..3 {
            let s = x1 + 14 * k;
            root.draw(&PathElement::new(
                vec![(s, y + 10), (s + 8, y + 10)],
                BLACK.stroke_width(2),
            ))?;
        }
        root.draw(&Text::new(
            "solar meridian".to_string(),
            (x1 + 44, y),
            note.clone(),
        ))?;
        let x2 = x1 + 210;
        root.draw(&Circle::new((x2 + 10, y + 10), 9, SUN_COLOR.filled()))?;
        root.draw(&Circle::new((x2 + 10, y + 10), 9, BLACK.stroke_width(2)))?;
        root.draw(&Text::new(
            "sun (a triangle on the FOV circle: the direction to a sun outside the FOV)"
                .to_string(),
            (x2 + 28, y),
            note.clone(),
        ))?;
        let y2 = y + 34;
        root.draw(&Circle::new((x0 + 10, y2 + 10), 6, WHITE.filled()))?;
        root.draw(&Circle::new((x0 + 10, y2 + 10), 6, BLACK.stroke_width(2)))?;
        root.draw(&Text::new(
            "neutral points of the fitted model".to_string(),
            (x0 + 28, y2),
            note.clone(),
        ))?;
        let x3 = x0 + 380;
        let grey = sky::NO_DATA;
        root.draw(&Rectangle::new(
            [(x3, y2 + 2), (x3 + 18, y2 + 18)],
            RGBColor(grey[0], grey[1], grey[2]).filled(),
        ))?;
        root.draw(&Text::new(
            "no usable unit / outside the FOV; AOP in the camera's ζ-plane, from +x (right) toward +y (down)".to_string(),
            (x3 + 28, y2),
            note,
        ))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::svg_texts;
    use crate::figures::sky::{Overlays, SunMark};

    #[test]
    fn residual_range_holds_most_residuals() {
        assert_eq!(residual_range(&[0.5, -0.9, f32::NAN]), 1.0);
        let mut v = vec![3.0f32; 1000];
        v[0] = 80.0;
        assert_eq!(residual_range(&v), 5.0);
        assert_eq!(residual_range(&[]), 15.0);
    }

    #[test]
    fn the_figure_is_wide_with_its_caption_bars_and_overlays() {
        let (w, h) = (60usize, 50usize);
        let fig = AopFigure {
            frame: 12,
            time: Some("2026-06-21 07:30:01 UTC".into()),
            calibration: Some("field".into()),
            heading_deg: 300.0,
            measured_heading_deg: Some(300.25),
            heading_error_deg: Some(0.25),
            fov_deg: 88.0,
            model: crate::sky::ModelKind::ImprovedBerry,
            width: w,
            height: h,
            measured: (0..w * h).map(|i| (i % 180) as f32 - 90.0).collect(),
            modelled: (0..w * h).map(|i| (i % 180) as f32 - 88.0).collect(),
            overlays: Overlays {
                fov_circle: (0..=36)
                    .map(|k| {
                        let a = f64::from(k) * 10f64.to_radians();
                        (30.0 + 20.0 * a.cos(), 25.0 + 20.0 * a.sin())
                    })
                    .collect(),
                meridian: vec![vec![(10.0, 25.0), (50.0, 25.0)]],
                sun: Some(SunMark::InView((40.0, 25.0))),
                neutral_points: vec![(20.0, 25.0)],
            },
        };
        let pic = AopPicture::new(&fig).unwrap();
        let r = pic.render().unwrap();
        assert_eq!(r.png.dimensions(), pic.size());
        assert!(r.png.width() >= 1600, "{}", r.png.width());
        let svg = &r.svg;
        let [l1, l2] = pic.caption();
        assert_eq!(
            l1,
            "Frame 12, 2026-06-21 07:30:01 UTC: improved-berry model, calibration “field”"
        );
        assert!(
            l2.contains("measured heading 300.25° (error +0.250°)"),
            "{l2}"
        );
        let texts = svg_texts(svg);
        for t in [
            l1.as_str(),
            &l2,
            RESIDUAL_BAR,
            WHEEL_TITLE,
            "Measured AOP (calibrated: field)",
        ] {
            assert_eq!(texts.iter().filter(|x| *x == t).count(), 1, "{t}");
        }
        // The residual is 2° everywhere: the bar spans ±2°, labelled at its ends and centre,
        // just after the wheel's labels.
        let wheel = texts.iter().position(|t| t == "−45°").unwrap();
        assert_eq!(texts[wheel + 1..wheel + 6], ["-2", "-1", "0", "+1", "+2"]);
        // Five rasters under the drawing: three panels, the wheel and the bar.
        assert_eq!(svg.matches("<image ").count(), 5);
        // The sun's mark is in the bitmap.
        assert!(r
            .png
            .pixels()
            .any(|p| p.0 == [SUN_COLOR.0, SUN_COLOR.1, SUN_COLOR.2]));
        let bad = AopFigure {
            modelled: vec![],
            ..fig
        };
        assert!(AopPicture::new(&bad).is_err());
    }
}
