//! The sky-image renderer every picture of the sky shares — the evaluation's AOP figures, the
//! calibration maps, a live view: a grid of per-unit values (AOP, DOP, an AOP residual, a
//! calibration parameter) through a colormap into an RGB image, with the overlays of the sky
//! geometry (FOV circle, solar meridian, sun, neutral points) drawn on top. No I/O.
//!
//! Grid coordinates: cell (x, y) is unit column `x` and row `y` of the grid, its centre at
//! (x + 0.5, y + 0.5); a grid starts at unit (`origin.1`, `origin.0`) of the sensor.

use super::canvas::ensure_font;
use crate::geometry::coordinates::{inverse_stereo, C64};
use crate::optics::Lens;
use crate::sky::SunPos;
use image::RgbImage;
use nalgebra::{Matrix3, Vector3};
use plotters::prelude::*;

/// The colour of a cell without a value (outside the FOV, or no usable unit).
pub const NO_DATA: [u8; 3] = [224, 224, 224];

/// How values become colours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Colormap {
    /// An axial angle in degrees (period 180°, the AOP): a circle of constant lightness in the
    /// OKLab space, so that no orientation looks brighter than another and 90° meets −90°.
    Aop,
    /// A signed value, blue (−`range`) through white (0) to red (+`range`), saturated beyond.
    Diverging {
        /// Value at full colour.
        range: f64,
    },
    /// A magnitude from `lo` (dark violet) to `hi` (yellow): viridis.
    Sequential {
        /// Value at the dark end.
        lo: f64,
        /// Value at the bright end.
        hi: f64,
    },
}

fn lerp(a: [u8; 3], b: [u8; 3], t: f64) -> [u8; 3] {
    std::array::from_fn(|k| {
        (f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * t).round() as u8
    })
}

fn ramp(anchors: &[[u8; 3]], t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * (anchors.len() - 1) as f64;
    let i = (t.floor() as usize).min(anchors.len() - 2);
    lerp(anchors[i], anchors[i + 1], t - i as f64)
}

/// ColorBrewer RdBu, blue end first.
const RDBU: [[u8; 3]; 7] = [
    [33, 102, 172],
    [103, 169, 207],
    [209, 229, 240],
    [247, 247, 247],
    [253, 219, 199],
    [239, 138, 98],
    [178, 24, 43],
];

/// Viridis at nine even steps.
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [72, 40, 120],
    [62, 74, 137],
    [49, 104, 142],
    [38, 130, 142],
    [31, 158, 137],
    [53, 183, 121],
    [109, 205, 89],
    [253, 231, 37],
];

/// The colour of OKLab (l, a, b) in sRGB, clipped to the gamut.
fn oklab(l: f64, a: f64, b: f64) -> [u8; 3] {
    let l_ = l + 0.396_337_777_4 * a + 0.215_803_757_3 * b;
    let m_ = l - 0.105_561_345_8 * a - 0.063_854_172_8 * b;
    let s_ = l - 0.089_484_177_5 * a - 1.291_485_548_0 * b;
    let (l3, m3, s3) = (l_.powi(3), m_.powi(3), s_.powi(3));
    let rgb = [
        4.076_741_662_1 * l3 - 3.307_711_591_3 * m3 + 0.230_969_929_2 * s3,
        -1.268_438_004_6 * l3 + 2.609_757_401_1 * m3 - 0.341_319_396_5 * s3,
        -0.004_196_086_3 * l3 - 0.703_418_614_7 * m3 + 1.707_614_701_0 * s3,
    ];
    rgb.map(|c| {
        let c = c.clamp(0.0, 1.0);
        let s = if c <= 0.003_130_8 {
            12.92 * c
        } else {
            1.055 * c.powf(1.0 / 2.4) - 0.055
        };
        (255.0 * s).round() as u8
    })
}

impl Colormap {
    /// The degree of polarization, 0 to 1.
    pub const DOP: Colormap = Colormap::Sequential { lo: 0.0, hi: 1.0 };

    /// The colour of `v`; [`NO_DATA`] for a non-finite value.
    pub fn color(&self, v: f64) -> [u8; 3] {
        if !v.is_finite() {
            return NO_DATA;
        }
        match *self {
            Colormap::Aop => {
                let h = (2.0 * v).to_radians();
                oklab(0.72, 0.13 * h.cos(), 0.13 * h.sin())
            }
            Colormap::Diverging { range } => ramp(&RDBU, 0.5 + 0.5 * v / range.max(1e-300)),
            Colormap::Sequential { lo, hi } => ramp(&VIRIDIS, (v - lo) / (hi - lo).max(1e-300)),
        }
    }
}

/// A grid of per-unit values, row-major; NaN: no value.
#[derive(Debug, Clone, Copy)]
pub struct SkyGrid<'a> {
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width × height` values.
    pub values: &'a [f32],
}

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
pub enum SkyImageError {
    /// The grid's values do not fill it.
    #[error("a {width}×{height} grid needs {} values, got {len}", width * height)]
    Size {
        /// Grid width.
        width: usize,
        /// Grid height.
        height: usize,
        /// Values given.
        len: usize,
    },
    /// The output has no pixel or the grid no cell.
    #[error("a {0}×{1} image of a sky grid has no pixel")]
    Empty(u32, u32),
    /// An overlay could not be drawn.
    #[error("drawing the overlays: {0}")]
    Overlay(String),
}

/// The largest size with the grid's aspect ratio inside `max_w × max_h` pixels.
pub fn fit(width: usize, height: usize, max_w: u32, max_h: u32) -> (u32, u32) {
    let s = (f64::from(max_w) / width.max(1) as f64).min(f64::from(max_h) / height.max(1) as f64);
    (
        ((width as f64 * s).floor() as u32).max(1),
        ((height as f64 * s).floor() as u32).max(1),
    )
}

/// The sun's mark on a sky image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SunMark {
    /// The sun is inside the FOV, at this grid point.
    InView((f64, f64)),
    /// The sun is outside the FOV (below its edge, or below the horizon): the point of the FOV
    /// circle in its direction, and the unit grid vector pointing out toward it.
    Outside {
        /// Where the FOV circle meets the sun's azimuth.
        edge: (f64, f64),
        /// Outward unit vector.
        toward: (f64, f64),
    },
}

/// The geometry drawn over a sky image, in grid coordinates.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overlays {
    /// The FOV circle (closed).
    pub fov_circle: Vec<(f64, f64)>,
    /// The solar meridian inside the FOV, as pieces of polyline.
    pub meridian: Vec<Vec<(f64, f64)>>,
    /// The sun.
    pub sun: Option<SunMark>,
    /// The neutral points of the model inside the FOV.
    pub neutral_points: Vec<(f64, f64)>,
}

/// What [`Overlays::compute`] needs: the lens, the FOV, where the grid starts and the sky.
#[derive(Debug, Clone, Copy)]
pub struct OverlayGeometry<'a> {
    /// The lens.
    pub lens: &'a Lens,
    /// Full FOV, degrees.
    pub fov_deg: f64,
    /// Sensor unit (row, col) of grid cell (0, 0).
    pub origin: (u32, u32),
    /// The sun in the levelled camera frame.
    pub sun: SunPos,
    /// Rotation C ← L from the levelled camera frame to the camera frame (None: level).
    pub camera_from_level: Option<Matrix3<f64>>,
    /// The neutral points in the levelled ζ-plane (None: the model has none apart from the sun
    /// and anti-sun, as Rayleigh's).
    pub neutral_zetas: Option<[C64; 4]>,
}

impl OverlayGeometry<'_> {
    fn camera_of(&self, d_l: &Vector3<f64>) -> Vector3<f64> {
        self.camera_from_level.map_or(*d_l, |r| r * d_l)
    }

    fn in_fov(&self, d_c: &Vector3<f64>) -> bool {
        let theta = d_c.x.hypot(d_c.y).atan2(d_c.z);
        theta <= 0.5 * self.fov_deg.to_radians() + 1e-9
    }

    /// The grid point of a camera-frame direction.
    fn grid(&self, d_c: &Vector3<f64>) -> Option<(f64, f64)> {
        let (u, v) = self.lens.project(d_c)?;
        // Unit (row, col) has its centre at raw pixel (2·col + 0.5, 2·row + 0.5).
        Some((
            (u - 0.5) / 2.0 - f64::from(self.origin.1),
            (v - 0.5) / 2.0 - f64::from(self.origin.0),
        ))
    }

    /// The camera direction at zenith angle `theta` and azimuth `phi` (camera frame).
    fn polar(theta: f64, phi: f64) -> Vector3<f64> {
        Vector3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        )
    }
}

impl Overlays {
    /// Moves every point through `f` (into the coordinates of a subsampled grid, say); the
    /// sun's outward direction keeps its sense.
    pub fn map_points(&mut self, f: impl Fn((f64, f64)) -> (f64, f64)) {
        for p in self
            .fov_circle
            .iter_mut()
            .chain(self.neutral_points.iter_mut())
        {
            *p = f(*p);
        }
        for p in self.meridian.iter_mut().flatten() {
            *p = f(*p);
        }
        self.sun = self.sun.map(|s| match s {
            SunMark::InView(p) => SunMark::InView(f(p)),
            SunMark::Outside { edge, toward } => SunMark::Outside {
                edge: f(edge),
                toward,
            },
        });
    }

    /// The overlays of one sky.
    pub fn compute(g: &OverlayGeometry<'_>) -> Self {
        let half = 0.5 * g.fov_deg.to_radians();
        let fov_circle = (0..=360)
            .filter_map(|k| g.grid(&OverlayGeometry::polar(half, f64::from(k).to_radians())))
            .collect();
        // The vertical great circle through the zenith and the sun, levelled frame.
        let (sc, cc) = g.sun.chi.sin_cos();
        let mut meridian = Vec::new();
        let mut piece: Vec<(f64, f64)> = Vec::new();
        for k in -360..=360 {
            let t = f64::from(k).to_radians() * 0.5;
            let d_l = Vector3::new(cc * t.sin(), sc * t.sin(), t.cos());
            let d_c = g.camera_of(&d_l);
            match (g.in_fov(&d_c), g.grid(&d_c)) {
                (true, Some(p)) => piece.push(p),
                _ => {
                    if piece.len() > 1 {
                        meridian.push(std::mem::take(&mut piece));
                    }
                    piece.clear();
                }
            }
        }
        if piece.len() > 1 {
            meridian.push(piece);
        }
        let s_c = g.camera_of(&g.sun.direction());
        let sun = if g.in_fov(&s_c) {
            g.grid(&s_c).map(SunMark::InView)
        } else {
            let phi = s_c.y.atan2(s_c.x);
            let edge = g.grid(&OverlayGeometry::polar(half, phi));
            let out = g.grid(&OverlayGeometry::polar(half * 0.98, phi));
            match (edge, out) {
                (Some(e), Some(i)) => {
                    let (dx, dy) = (e.0 - i.0, e.1 - i.1);
                    let n = dx.hypot(dy);
                    (n > 0.0).then(|| SunMark::Outside {
                        edge: e,
                        toward: (dx / n, dy / n),
                    })
                }
                _ => None,
            }
        };
        let neutral_points = g
            .neutral_zetas
            .iter()
            .flatten()
            .filter(|z| z.norm().is_finite())
            .map(|z| g.camera_of(&inverse_stereo(*z)))
            .filter(|d| g.in_fov(d))
            .filter_map(|d| g.grid(&d))
            .collect();
        Overlays {
            fov_circle,
            meridian,
            sun,
            neutral_points,
        }
    }
}

/// How a cell larger than one output pixel's share is reduced when the image is smaller than
/// the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reduce {
    /// The cell under the pixel's centre (angles, where averaging would mislead).
    Nearest,
    /// The value of largest magnitude among the cells under the pixel, so that a single bad
    /// unit (dust, a defective pixel) stays visible at any size.
    Extreme,
}

/// Renders `grid` through `map` into a `size` image, with `overlays` on top.
pub fn render(
    grid: &SkyGrid<'_>,
    map: &Colormap,
    reduce: Reduce,
    size: (u32, u32),
    overlays: Option<&Overlays>,
) -> Result<RgbImage, SkyImageError> {
    let (w, h) = (grid.width, grid.height);
    if grid.values.len() != w * h {
        return Err(SkyImageError::Size {
            width: w,
            height: h,
            len: grid.values.len(),
        });
    }
    if size.0 == 0 || size.1 == 0 || w == 0 || h == 0 {
        return Err(SkyImageError::Empty(size.0, size.1));
    }
    let sx = f64::from(size.0) / w as f64;
    let sy = f64::from(size.1) / h as f64;
    let mut img = RgbImage::new(size.0, size.1);
    let pixels = u64::from(size.0) * u64::from(size.1);
    let nearest = reduce == Reduce::Nearest || (sx >= 1.0 && sy >= 1.0);
    // An image larger than its grid (the live view's) repeats each cell's colour over several
    // pixels: the colour, whose conversion is the costly part, is made once a cell.
    if nearest && (w * h) as u64 <= pixels {
        let colors: Vec<[u8; 3]> = grid
            .values
            .iter()
            .map(|&v| map.color(f64::from(v)))
            .collect();
        for (px, py, p) in img.enumerate_pixels_mut() {
            let cx = (((f64::from(px) + 0.5) / sx) as usize).min(w - 1);
            let cy = (((f64::from(py) + 0.5) / sy) as usize).min(h - 1);
            *p = image::Rgb(colors[cy * w + cx]);
        }
        if let Some(o) = overlays {
            draw_overlays(&mut img, o, (sx, sy)).map_err(SkyImageError::Overlay)?;
        }
        return Ok(img);
    }
    for (px, py, p) in img.enumerate_pixels_mut() {
        let cx = ((f64::from(px) + 0.5) / sx) as usize;
        let cy = ((f64::from(py) + 0.5) / sy) as usize;
        let v = match reduce {
            Reduce::Extreme if sx < 1.0 || sy < 1.0 => {
                let x0 = (f64::from(px) / sx) as usize;
                let x1 = ((f64::from(px + 1) / sx).ceil() as usize).clamp(x0 + 1, w);
                let y0 = (f64::from(py) / sy) as usize;
                let y1 = ((f64::from(py + 1) / sy).ceil() as usize).clamp(y0 + 1, h);
                let mut best = f32::NAN;
                for y in y0..y1 {
                    for v in &grid.values[y * w + x0..y * w + x1] {
                        if v.is_finite() && (best.is_nan() || v.abs() > best.abs()) {
                            best = *v;
                        }
                    }
                }
                best
            }
            _ => grid.values[cy.min(h - 1) * w + cx.min(w - 1)],
        };
        *p = image::Rgb(map.color(f64::from(v)));
    }
    if let Some(o) = overlays {
        draw_overlays(&mut img, o, (sx, sy)).map_err(SkyImageError::Overlay)?;
    }
    Ok(img)
}

/// Colour of the sun's mark.
pub const SUN_COLOR: RGBColor = RGBColor(255, 215, 0);

fn draw_overlays(img: &mut RgbImage, o: &Overlays, (sx, sy): (f64, f64)) -> Result<(), String> {
    ensure_font();
    let size = img.dimensions();
    let root = BitMapBackend::with_buffer(img.as_mut(), size).into_drawing_area();
    let px = |p: &(f64, f64)| {
        (
            ((p.0 + 0.5) * sx).round() as i32,
            ((p.1 + 0.5) * sy).round() as i32,
        )
    };
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let black = BLACK.stroke_width(2);
    if !o.fov_circle.is_empty() {
        root.draw(&PathElement::new(
            o.fov_circle.iter().map(px).collect::<Vec<_>>(),
            black,
        ))
        .map_err(e)?;
    }
    let dash = 8.0 * sx.min(sy).clamp(1.0, 2.0);
    for piece in &o.meridian {
        for run in dashes(
            &piece
                .iter()
                .map(|p| ((p.0 + 0.5) * sx, (p.1 + 0.5) * sy))
                .collect::<Vec<_>>(),
            dash,
        ) {
            let pts: Vec<(i32, i32)> = run
                .iter()
                .map(|p| (p.0.round() as i32, p.1.round() as i32))
                .collect();
            root.draw(&PathElement::new(pts, black)).map_err(e)?;
        }
    }
    let r = (6.0 * sx.min(sy).clamp(1.0, 2.0)).round() as i32;
    for p in &o.neutral_points {
        let c = px(p);
        root.draw(&Circle::new(c, r, WHITE.filled())).map_err(e)?;
        root.draw(&Circle::new(c, r, BLACK.stroke_width(2)))
            .map_err(e)?;
    }
    match o.sun {
        Some(SunMark::InView(p)) => {
            let c = px(&p);
            root.draw(&Circle::new(c, r + 4, SUN_COLOR.filled()))
                .map_err(e)?;
            root.draw(&Circle::new(c, r + 4, BLACK.stroke_width(2)))
                .map_err(e)?;
        }
        Some(SunMark::Outside { edge, toward }) => {
            // An arrow on the FOV circle pointing out toward the sun.
            let tip = px(&edge);
            let l = f64::from(3 * r + 6);
            let (tx, ty) = toward;
            let base = (f64::from(tip.0) - l * tx, f64::from(tip.1) - l * ty);
            let side = |s: f64| {
                (
                    (base.0 - s * ty * l * 0.45).round() as i32,
                    (base.1 + s * tx * l * 0.45).round() as i32,
                )
            };
            root.draw(&Polygon::new(
                vec![tip, side(1.0), side(-1.0)],
                SUN_COLOR.filled(),
            ))
            .map_err(e)?;
            root.draw(&PathElement::new(
                vec![tip, side(1.0), side(-1.0), tip],
                BLACK.stroke_width(2),
            ))
            .map_err(e)?;
        }
        None => {}
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The "on" runs of a dashed polyline: `dash` pixels on, `dash` off, along its length.
fn dashes(pts: &[(f64, f64)], dash: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut at = 0.0;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        let mut t = 0.0;
        while t < len {
            let phase = at % (2.0 * dash);
            let step = if phase < dash {
                dash - phase
            } else {
                2.0 * dash - phase
            }
            .min(len - t);
            let p = |u: f64| (a.0 + (b.0 - a.0) * u / len, a.1 + (b.1 - a.1) * u / len);
            if phase < dash {
                if run.is_empty() {
                    run.push(p(t));
                }
                run.push(p(t + step));
            } else if !run.is_empty() {
                out.push(std::mem::take(&mut run));
            }
            t += step;
            at += step;
        }
    }
    if run.len() > 1 {
        out.push(run);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormaps_wrap_diverge_and_mark_missing_values() {
        let m = Colormap::Aop;
        assert_eq!(m.color(90.0), m.color(-90.0));
        assert_eq!(m.color(10.0), m.color(190.0));
        assert_ne!(m.color(0.0), m.color(45.0));
        assert_ne!(m.color(0.0), m.color(90.0));
        // Constant lightness: no orientation is near black or white.
        for d in (0..180).step_by(5) {
            let c = m.color(f64::from(d));
            let luma =
                0.2126 * f64::from(c[0]) + 0.7152 * f64::from(c[1]) + 0.0722 * f64::from(c[2]);
            assert!((90.0..220.0).contains(&luma), "{d}: {c:?} {luma}");
        }
        let d = Colormap::Diverging { range: 15.0 };
        assert_eq!(d.color(0.0), [247, 247, 247]);
        assert_eq!(d.color(15.0), RDBU[6]);
        assert_eq!(d.color(100.0), RDBU[6]);
        assert_eq!(d.color(-15.0), RDBU[0]);
        assert_eq!(d.color(f64::NAN), NO_DATA);
        let s = Colormap::Sequential { lo: 0.0, hi: 2.0 };
        assert_eq!(s.color(0.0), VIRIDIS[0]);
        assert_eq!(s.color(2.0), VIRIDIS[8]);
    }

    #[test]
    fn extreme_reduction_keeps_a_single_bad_unit_visible() {
        let mut v = vec![0.0f32; 100 * 100];
        v[37 * 100 + 61] = 5.0;
        let g = SkyGrid {
            width: 100,
            height: 100,
            values: &v,
        };
        let map = Colormap::Diverging { range: 5.0 };
        let red = |img: &RgbImage| img.pixels().filter(|p| p.0 == RDBU[6]).count();
        let img = render(&g, &map, Reduce::Extreme, (25, 25), None).unwrap();
        assert_eq!(red(&img), 1);
        assert_eq!(img.get_pixel(15, 9).0, RDBU[6]);
        // Nearest sampling can miss it; upscaled both give a 4×4 block.
        let big = render(&g, &map, Reduce::Extreme, (400, 400), None).unwrap();
        assert_eq!(red(&big), 16);
        assert!(render(&g, &map, Reduce::Nearest, (0, 4), None).is_err());
        let short = SkyGrid {
            values: &v[..10],
            ..g
        };
        assert!(matches!(
            render(&short, &map, Reduce::Nearest, (4, 4), None),
            Err(SkyImageError::Size { len: 10, .. })
        ));
    }

    #[test]
    fn dashes_alternate_along_the_length() {
        let d = dashes(&[(0.0, 0.0), (25.0, 0.0), (25.0, 10.0)], 5.0);
        let starts: Vec<(f64, f64)> = d.iter().map(|r| r[0]).collect();
        assert_eq!(starts, [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0), (25.0, 5.0)]);
        assert_eq!(d[2], [(20.0, 0.0), (25.0, 0.0)]);
        assert_eq!(d[3], [(25.0, 5.0), (25.0, 10.0)]);
    }

    #[test]
    fn overlays_follow_the_sun_and_the_lens() {
        // An equidistant fisheye centred on a 400×400 raw sensor (200×200 units).
        let lens = Lens::Equidistant {
            f: 100.0,
            cx: 200.0,
            cy: 200.0,
        };
        let geometry = |elevation_deg: f64| OverlayGeometry {
            lens: &lens,
            fov_deg: 90.0,
            origin: (0, 0),
            sun: SunPos::new(0.0, elevation_deg.to_radians()),
            camera_from_level: None,
            neutral_zetas: None,
        };
        let o = Overlays::compute(&geometry(60.0));
        // Sun at χ = 0 (camera +x), 30° from the zenith: r = f·θ raw pixels right of centre.
        let r = 100.0 * 30f64.to_radians();
        match o.sun {
            Some(SunMark::InView((x, y))) => {
                assert!((x - ((200.0 + r - 0.5) / 2.0)).abs() < 1e-6, "{x}");
                assert!((y - 99.75).abs() < 1e-6, "{y}");
            }
            other => panic!("{other:?}"),
        }
        // The FOV circle: radius f·45° raw pixels, i.e. half that in units.
        let rc = 0.5 * 100.0 * 45f64.to_radians();
        for p in &o.fov_circle {
            let d = (p.0 - 99.75).hypot(p.1 - 99.75);
            assert!((d - rc).abs() < 1e-6, "{d}");
        }
        // The meridian is one straight line through the centre along x.
        assert_eq!(o.meridian.len(), 1);
        assert!(o.meridian[0].iter().all(|p| (p.1 - 99.75).abs() < 1e-6));
        // A low sun is outside the 90° FOV: an arrow on the circle pointing to +x.
        let o = Overlays::compute(&geometry(20.0));
        match o.sun {
            Some(SunMark::Outside { edge, toward }) => {
                assert!((edge.0 - (99.75 + rc)).abs() < 1e-6, "{edge:?}");
                assert!((toward.0 - 1.0).abs() < 1e-9 && toward.1.abs() < 1e-9);
            }
            other => panic!("{other:?}"),
        }
        let img = render(
            &SkyGrid {
                width: 200,
                height: 200,
                values: &vec![0.0; 40_000],
            },
            &Colormap::Aop,
            Reduce::Nearest,
            (400, 400),
            Some(&o),
        )
        .unwrap();
        assert!(img
            .pixels()
            .any(|p| p.0 == [SUN_COLOR.0, SUN_COLOR.1, SUN_COLOR.2]));
    }
}
