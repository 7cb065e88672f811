//! The two outputs of a figure from one drawing: a PNG buffer and an SVG string. Raster
//! panels (sky images) are placed beneath the vector drawing: copied into the bitmap, and
//! embedded in the SVG as PNG images.

use base64::Engine as _;
use image::ImageEncoder as _;
use image::RgbImage;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, see assets/fonts/DejaVuSans-LICENSE.txt).
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The family every figure's text is set in.
pub(crate) const FONT: &str = "sans-serif";

/// Errors of rendering a figure.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// The drawing backend refused an element.
    #[error("drawing the {figure} figure: {reason}")]
    Draw {
        /// Which figure.
        figure: &'static str,
        /// Why.
        reason: String,
    },
    /// The data cannot be pictured.
    #[error("the {figure} figure: {reason}")]
    Data {
        /// Which figure.
        figure: &'static str,
        /// Why.
        reason: String,
    },
}

/// A figure rendered both ways.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// The bitmap.
    pub png: RgbImage,
    /// The same drawing as SVG.
    pub svg: String,
}

/// Registers the embedded font once; later calls do nothing.
pub(crate) fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are the bundled font file: parsing them cannot fail at run time unless
        // the file in the repository is broken, which every figure test would show.
        if plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU_SANS).is_err() {
            tracing::error!("the embedded DejaVu Sans font does not parse");
        }
    });
}

/// A raster panel at a pixel position of the figure.
pub(crate) struct Raster {
    /// Top-left corner, figure pixels.
    pub at: (i32, i32),
    /// The pixels.
    pub image: RgbImage,
}

/// The vector part of a figure, drawn the same way on either backend.
pub(crate) trait Drawing {
    /// The figure's name, for errors.
    const NAME: &'static str;
    /// Draws on `root` (already white, rasters already in place).
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>;
}

fn draw_error<E: std::error::Error + Send + Sync>(
    figure: &'static str,
    e: DrawingAreaErrorKind<E>,
) -> FigureError {
    FigureError::Draw {
        figure,
        reason: e.to_string(),
    }
}

/// The bitmap of `d` on a `size` canvas over `rasters`.
pub(crate) fn png<D: Drawing>(
    d: &D,
    size: (u32, u32),
    rasters: &[Raster],
) -> Result<RgbImage, FigureError> {
    ensure_font();
    let mut img = RgbImage::from_pixel(size.0, size.1, image::Rgb([255, 255, 255]));
    for r in rasters {
        image::imageops::overlay(&mut img, &r.image, i64::from(r.at.0), i64::from(r.at.1));
    }
    {
        let root = BitMapBackend::with_buffer(img.as_mut(), size).into_drawing_area();
        d.draw(&root).map_err(|e| draw_error(D::NAME, e))?;
        root.present().map_err(|e| draw_error(D::NAME, e))?;
    }
    Ok(img)
}

/// The SVG of `d` on a `size` canvas over `rasters` (embedded as PNG data).
pub(crate) fn svg<D: Drawing>(
    d: &D,
    size: (u32, u32),
    rasters: &[Raster],
) -> Result<String, FigureError> {
    ensure_font();
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        d.draw(&root).map_err(|e| draw_error(D::NAME, e))?;
        root.present().map_err(|e| draw_error(D::NAME, e))?;
    }
    // Beneath everything plotters drew: the white page and the rasters.
    let mut under = format!(
        r##"<rect x="0" y="0" width="{}" height="{}" fill="#FFFFFF"/>"##,
        size.0, size.1
    );
    for r in rasters {
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(
                r.image.as_raw(),
                r.image.width(),
                r.image.height(),
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| FigureError::Draw {
                figure: D::NAME,
                reason: format!("encoding a raster panel: {e}"),
            })?;
        under += &format!(
            "\n<image x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" image-rendering=\"pixelated\" href=\"data:image/png;base64,{}\"/>",
            r.at.0,
            r.at.1,
            r.image.width(),
            r.image.height(),
            base64::engine::general_purpose::STANDARD.encode(&png)
        );
    }
    let header_end = out
        .find("<svg")
        .and_then(|s| out[s..].find('>').map(|e| s + e + 1))
        .ok_or_else(|| FigureError::Draw {
            figure: D::NAME,
            reason: "the SVG backend wrote no <svg> element".into(),
        })?;
    out.insert_str(header_end, &format!("\n{under}"));
    Ok(out)
}

/// Both renderings.
pub(crate) fn both<D: Drawing>(
    d: &D,
    size: (u32, u32),
    rasters: &[Raster],
) -> Result<Rendered, FigureError> {
    Ok(Rendered {
        png: png(d, size, rasters)?,
        svg: svg(d, size, rasters)?,
    })
}

/// An axis or colour-bar tick label: at most four decimals, no trailing zeros, no minus sign
/// on zero.
pub(crate) fn tick(v: &f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.into()
    }
}

/// The text elements of an SVG that plotters wrote, unescaped, in drawing order.
#[cfg(test)]
pub(crate) fn svg_texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = &t[t.find('>')? + 1..t.find("</text>")?];
            Some(
                body.trim()
                    .replace("&lt;", "<")
                    .replace("&gt;", ">")
                    .replace("&apos;", "'")
                    .replace("&quot;", "\"")
                    .replace("&amp;", "&"),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn ticks_are_short_and_zero_is_unsigned() {
        use super::tick;
        assert_eq!(tick(&-0.00001), "0");
        assert_eq!(tick(&0.25), "0.25");
        assert_eq!(tick(&-2.0), "-2");
        assert_eq!(tick(&1.25), "1.25");
        assert_eq!(tick(&400.0), "400");
    }
}
