//! Pictures of an evaluation, rendered without a plotting library: heading error against
//! frame (one line per series), and measured AOP beside model AOP and residual (the paper's
//! Fig. 6) with a cyclic colormap. Images are returned in memory; writing them is the caller's.

use super::tables::AopFigure;
use image::{Rgb, RgbImage};

/// 3×5 glyphs (rows top to bottom, 3 bits each, MSB left).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        ':' => [0, 2, 0, 2, 0],
        '(' => [2, 4, 4, 4, 2],
        ')' => [2, 1, 1, 1, 2],
        '%' => [5, 1, 2, 4, 5],
        '/' => [1, 1, 2, 4, 4],
        '=' => [0, 7, 0, 7, 0],
        '+' => [0, 2, 7, 2, 0],
        '°' => [2, 5, 2, 0, 0],
        _ => [0; 5],
    }
}

/// Draws `text` with its top-left corner at (x, y), glyph pixels `scale`×`scale`.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: i64, color: Rgb<u8>) {
    let mut cx = x;
    for ch in text.chars() {
        let g = glyph(ch);
        for (r, bits) in g.iter().enumerate() {
            for c in 0..3 {
                if bits >> (2 - c) & 1 == 1 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(img, cx + c * scale + dx, y + r as i64 * scale + dy, color);
                        }
                    }
                }
            }
        }
        cx += 4 * scale;
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, color: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, color);
    }
}

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), color: Rgb<u8>) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (x0 + t * (x1 - x0), y0 + t * (y1 - y0));
        put(img, x.round() as i64, y.round() as i64, color);
        put(img, x.round() as i64, y.round() as i64 + 1, color);
    }
}

/// Distinct colours for series.
const PALETTE: [[u8; 3]; 12] = [
    [214, 39, 40],
    [31, 119, 180],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [128, 0, 0],
    [188, 189, 34],
    [23, 190, 207],
    [0, 0, 128],
    [255, 187, 120],
];

/// A "nice" tick step for a range.
fn tick_step(range: f64, ticks: f64) -> f64 {
    let raw = (range / ticks).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    let n = raw / mag;
    mag * if n < 1.5 {
        1.0
    } else if n < 3.5 {
        2.0
    } else if n < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn label_of(v: f64, step: f64) -> String {
    // A tick at zero reached by adding steps can be -0.0 or -1e-17: print it as 0.
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    if step >= 1.0 {
        format!("{v:.0}")
    } else if step >= 0.1 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Heading error (degrees) against frame index, one line per `(label, errors)` series; frames
/// without a heading leave a gap, and a series without any heading is drawn nowhere and left
/// out of the legend. The y range is symmetric and clipped at ±`clip_deg`. No series colour is
/// the grey of the grid and the zero line.
pub fn heading_error_plot(series: &[(String, Vec<Option<f64>>)], clip_deg: f64) -> RgbImage {
    let (w, h) = (1000u32, 560u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let (left, right, top, bottom) = (80.0, 20.0, 40.0, 60.0);
    let pw = f64::from(w) - left - right;
    let ph = f64::from(h) - top - bottom;
    let n = series.iter().map(|s| s.1.len()).max().unwrap_or(0).max(2);
    let ymax = series
        .iter()
        .flat_map(|s| s.1.iter().flatten())
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .clamp(0.5, clip_deg.max(0.5))
        * 1.1;
    let xs = |i: f64| left + pw * i / (n - 1) as f64;
    let ys = |v: f64| top + ph * (0.5 - 0.5 * v.clamp(-ymax, ymax) / ymax);
    let black = Rgb([0, 0, 0]);
    let grey = Rgb([220, 220, 220]);
    // Grid and ticks.
    let ystep = tick_step(2.0 * ymax, 8.0);
    let mut v = -(ymax / ystep).floor() * ystep;
    while v <= ymax + 1e-9 {
        let y = ys(v);
        line(&mut img, (left, y), (left + pw, y), grey);
        let l = label_of(v, ystep);
        draw_text(
            &mut img,
            (left - 8.0) as i64 - 8 * l.len() as i64,
            y as i64 - 5,
            &l,
            2,
            black,
        );
        v += ystep;
    }
    let xstep = tick_step(n as f64, 10.0).max(1.0);
    let mut f = 0.0;
    while f <= (n - 1) as f64 + 1e-9 {
        let x = xs(f);
        line(&mut img, (x, top), (x, top + ph), grey);
        let l = format!("{f:.0}");
        draw_text(
            &mut img,
            x as i64 - 4 * l.len() as i64,
            (top + ph + 8.0) as i64,
            &l,
            2,
            black,
        );
        f += xstep;
    }
    line(&mut img, (left, top), (left, top + ph), black);
    line(&mut img, (left, top + ph), (left + pw, top + ph), black);
    line(
        &mut img,
        (left, ys(0.0)),
        (left + pw, ys(0.0)),
        Rgb([150, 150, 150]),
    );
    draw_text(
        &mut img,
        (left + pw / 2.0) as i64 - 40,
        (top + ph + 32.0) as i64,
        "FRAME",
        3,
        black,
    );
    draw_text(&mut img, 8, 8, "HEADING ERROR (DEG)", 3, black);
    let mut legend_row = 0i64;
    for (k, (label, errs)) in series.iter().enumerate() {
        if errs.iter().all(Option::is_none) {
            continue;
        }
        let c = PALETTE[k % PALETTE.len()];
        let color = Rgb(c);
        let mut prev: Option<(f64, f64)> = None;
        for (i, e) in errs.iter().enumerate() {
            match e {
                Some(v) => {
                    let p = (xs(i as f64), ys(*v));
                    if let Some(q) = prev {
                        line(&mut img, q, p, color);
                    } else {
                        put(&mut img, p.0 as i64, p.1 as i64, color);
                    }
                    prev = Some(p);
                }
                None => prev = None,
            }
        }
        // Legend.
        let lx = left as i64 + 16;
        let ly = 8 + 16 * legend_row;
        legend_row += 1;
        for dx in 0..24 {
            for dy in 0..4 {
                put(&mut img, lx + dx, ly + 4 + dy, color);
            }
        }
        draw_text(&mut img, lx + 32, ly, label, 2, black);
    }
    img
}

/// Cyclic colour of an axial angle (degrees, period 180°).
pub fn cyclic_color(deg: f64) -> Rgb<u8> {
    let hue = (deg.rem_euclid(180.0) / 180.0) * 6.0;
    let x = 1.0 - (hue % 2.0 - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let f = |v: f64| (40.0 + 200.0 * v) as u8;
    Rgb([f(r), f(g), f(b)])
}

/// Diverging colour of a residual (degrees), saturated at ±`range`.
pub fn residual_color(deg: f64, range: f64) -> Rgb<u8> {
    let t = (deg / range).clamp(-1.0, 1.0);
    if t >= 0.0 {
        let v = (255.0 * (1.0 - t)) as u8;
        Rgb([255, v, v])
    } else {
        let v = (255.0 * (1.0 + t)) as u8;
        Rgb([v, v, 255])
    }
}

/// Measured AOP | model AOP | residual (model − measured, wrapped, ±15° full colour), one
/// pixel per unit (scaled up to at least 200 pixels), with titles. Grey: no usable unit.
pub fn aop_figure(fig: &AopFigure) -> RgbImage {
    let scale = (200 / fig.width.max(1)).max(1) as u32;
    let (pw, ph) = (fig.width as u32 * scale, fig.height as u32 * scale);
    let gap = 20;
    let title = 40;
    let w = 3 * pw + 4 * gap;
    let bar = 16;
    let h = ph + title + gap + 30 + bar + 24;
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let black = Rgb([0, 0, 0]);
    let panels = ["MEASURED AOP", "MODEL AOP", "RESIDUAL +-15 DEG"];
    let font = if pw >= 16 * 12 { 3 } else { 2 };
    for (p, name) in panels.iter().enumerate() {
        let x0 = gap + p as u32 * (pw + gap);
        draw_text(&mut img, i64::from(x0), 10, name, font, black);
        for r in 0..fig.height {
            for c in 0..fig.width {
                let m = fig.measured[r * fig.width + c];
                let s = fig.modelled[r * fig.width + c];
                let color = match p {
                    0 if m.is_finite() => cyclic_color(f64::from(m)),
                    1 if s.is_finite() => cyclic_color(f64::from(s)),
                    2 if m.is_finite() && s.is_finite() => {
                        residual_color(crate::angles::wrap_axial_deg(f64::from(s - m)), 15.0)
                    }
                    _ => Rgb([235, 235, 235]),
                };
                for dy in 0..scale {
                    for dx in 0..scale {
                        img.put_pixel(
                            x0 + c as u32 * scale + dx,
                            title + r as u32 * scale + dy,
                            color,
                        );
                    }
                }
            }
        }
    }
    // Colour bars: the cyclic AOP scale under the first two panels, the residual scale under
    // the third, with their end values.
    let y0 = title + ph + 8;
    for p in 0..3u32 {
        let x0 = gap + p * (pw + gap);
        for dx in 0..pw {
            let t = f64::from(dx) / f64::from(pw.max(2) - 1);
            let color = if p < 2 {
                cyclic_color(-90.0 + 180.0 * t)
            } else {
                residual_color(-15.0 + 30.0 * t, 15.0)
            };
            for dy in 0..bar {
                img.put_pixel(x0 + dx, y0 + dy, color);
            }
        }
        let (lo, hi) = if p < 2 {
            ("-90", "90 DEG")
        } else {
            ("-15", "15 DEG")
        };
        let ly = i64::from(y0 + bar + 4);
        draw_text(&mut img, i64::from(x0), ly, lo, 2, black);
        let hx = i64::from(x0 + pw) - 8 * hi.len() as i64;
        draw_text(&mut img, hx, ly, hi, 2, black);
    }
    let calibration = match &fig.calibration {
        Some(c) => format!("CAL {c}"),
        None => "UNCALIBRATED".to_string(),
    };
    let caption = format!(
        "FRAME {}  HEADING {:.1}  MODEL {}  {}",
        fig.frame,
        fig.heading_deg,
        fig.model.name(),
        calibration
    );
    draw_text(
        &mut img,
        i64::from(gap),
        i64::from(y0 + bar + 24),
        &caption,
        2,
        black,
    );
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_have_content() {
        let s = vec![
            (
                "A".to_string(),
                (0..50).map(|i| Some((i as f64 * 0.3).sin())).collect(),
            ),
            (
                "B".to_string(),
                (0..50)
                    .map(|i| if i == 7 { None } else { Some(0.2) })
                    .collect(),
            ),
        ];
        let img = heading_error_plot(&s, 30.0);
        let red = img.pixels().filter(|p| p.0 == PALETTE[0]).count();
        assert!(red > 100, "{red}");
        // No series colour is the zero line's grey.
        assert!(!PALETTE.contains(&[150, 150, 150]) && !PALETTE.contains(&[220, 220, 220]));
        // A series without a heading takes no legend row; the next one takes its place.
        let empty = vec![("NONE".to_string(), vec![None; 50]), s[0].clone()];
        let img2 = heading_error_plot(&empty, 30.0);
        let in_legend = |img: &RgbImage, c: [u8; 3]| {
            (0..40).any(|y| (0..img.width()).any(|x| img.get_pixel(x, y).0 == c))
        };
        assert!(!in_legend(&img2, PALETTE[0]));
        assert!(in_legend(&img2, PALETTE[1]));
        assert_eq!(label_of(-1e-17, 0.5), "0.0");
        assert_eq!(label_of(-0.0, 2.0), "0");
        let fig = AopFigure {
            frame: 0,
            calibration: Some("field".into()),
            heading_deg: 0.0,
            model: crate::sky::ModelKind::ImprovedBerry,
            width: 10,
            height: 8,
            measured: (0..80).map(|i| i as f32).collect(),
            modelled: (0..80).map(|i| i as f32 + 5.0).collect(),
        };
        let img = aop_figure(&fig);
        assert!(img.width() > 3 * 200);
        assert_ne!(cyclic_color(0.0), cyclic_color(90.0));
        assert_eq!(cyclic_color(0.0), cyclic_color(180.0));
    }
}
