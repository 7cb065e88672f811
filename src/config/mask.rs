//! `[mask]`: the static mask of the vehicle's own parts in view (a roof bar, an antenna), as
//! an image and/or a list of polygons in raw pixels of the delivered frames. Checked when the
//! configuration is validated (the polygons) and when the engine configuration is built (the
//! image, read then), each with an error naming the key and the reason.

use super::{invalid, ConfigError};
use crate::formats::frame_file::{load_frame_with, FrameFileError, LoadOptions};
use crate::measure::SensorMask;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[mask]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaskSection {
    /// An 8- or 16-bit grayscale PGM, PNG or TIFF image of the frames' size (raw pixels),
    /// nonzero = masked. A relative path is resolved against the configuration file's
    /// directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    /// Polygons of masked pixels, each a list of at least 3 vertices [u, v] in raw pixels of
    /// the frames (u the column, v the row, pixel centres at integers); at most
    /// [`crate::measure::MAX_MASK_POLYGONS`] polygons and
    /// [`crate::measure::MAX_MASK_VERTICES`] vertices in all.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub polygons: Vec<Vec<[f64; 2]>>,
}

/// Checks `[mask]` for frames of `frame` = (width, height) raw pixels, without reading the
/// file.
pub(super) fn validate(m: &MaskSection, frame: (u32, u32)) -> Result<(), ConfigError> {
    if let Some(file) = &m.file {
        if file.as_os_str().is_empty() {
            return Err(invalid(
                "mask.file",
                "mask.file: is empty (leave the key out for no mask image)".to_string(),
            ));
        }
    }
    if !m.polygons.is_empty() {
        SensorMask::from_polygons(&m.polygons, frame)
            .map_err(|e| invalid("mask.polygons", format!("mask.polygons: {e}")))?;
    }
    Ok(())
}

impl MaskSection {
    /// The mask for frames of `frame` = (width, height): the image's nonzero pixels and the
    /// polygons' together; None when neither is configured.
    pub fn load(&self, frame: (u32, u32)) -> Result<Option<SensorMask>, ConfigError> {
        let polygons = (!self.polygons.is_empty())
            .then(|| SensorMask::from_polygons(&self.polygons, frame))
            .transpose()
            .map_err(|e| invalid("mask.polygons", format!("mask.polygons: {e}")))?;
        let image = match &self.file {
            None => None,
            Some(path) => {
                // Read as a frame file is: regular files only, and the header's size checked
                // against the frames' before anything is decoded.
                let options = LoadOptions {
                    sensor: Some(frame),
                    ..LoadOptions::default()
                };
                let cannot = |e: &dyn std::fmt::Display| {
                    invalid(
                        "mask.file",
                        format!("mask.file: cannot read the mask image: {e}"),
                    )
                };
                let img = load_frame_with(path, &options).map_err(|e| match e {
                    // The size said as a mask's, not as a frame's against the sensor.
                    FrameFileError::Size { width, height, .. } => invalid(
                        "mask.file",
                        format!(
                            "mask.file: {}: the mask is {width}×{height} pixels but the frames \
                             are {}×{}",
                            path.display(),
                            frame.0,
                            frame.1
                        ),
                    ),
                    other => cannot(&other),
                })?;
                let f = img.as_frame().map_err(|e| cannot(&e))?;
                let samples = (0..img.height).flat_map(|v| (0..img.width).map(move |u| (u, v)));
                let m = SensorMask::from_samples(
                    img.width,
                    img.height,
                    samples.map(|(u, v)| f.pixel(u, v) != 0),
                    frame,
                )
                .map_err(|e| invalid("mask.file", format!("mask.file: {}: {e}", path.display())))?;
                Some(m)
            }
        };
        Ok(match (image, polygons) {
            (None, None) => None,
            (Some(m), None) | (None, Some(m)) => Some(m),
            (Some(a), Some(b)) => Some(a.union(&b)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mask_image_of_the_wrong_size_or_unreadable_is_refused_naming_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mask.png");
        image::GrayImage::from_fn(8, 6, |u, v| image::Luma([u8::from(u < 2 && v < 2) * 255]))
            .save(&path)
            .unwrap();
        let m = MaskSection {
            file: Some(path.clone()),
            polygons: vec![vec![[5.0, 3.0], [7.0, 3.0], [7.0, 5.0]]],
        };
        let mask = m.load((8, 6)).unwrap().unwrap();
        assert!(mask.covers_unit(0, 0) && mask.is_masked(6, 4) && !mask.is_masked(4, 4));
        let e = m.load((16, 12)).unwrap_err().to_string();
        assert!(
            e.starts_with("mask.polygons: polygon 0: vertex") || e.contains("mask.file"),
            "{e}"
        );
        let e = MaskSection {
            file: Some(path),
            polygons: vec![],
        }
        .load((16, 12))
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("mask.file: ")
                && e.ends_with("mask.png: the mask is 8×6 pixels but the frames are 16×12"),
            "{e}"
        );
        // Not a regular file: refused before anything is read (a FIFO would block).
        let e = MaskSection {
            file: Some("/dev/zero".into()),
            polygons: vec![],
        }
        .load((8, 6))
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("mask.file: cannot read the mask image: ")
                && e.contains("/dev/zero")
                && e.contains("not a regular file"),
            "{e}"
        );
        // A header claiming a huge image is refused from the header.
        let big = dir.path().join("big.pgm");
        let mut bytes = b"P5\n200000 200000\n255\n".to_vec();
        bytes.extend_from_slice(&[0; 64]);
        std::fs::write(&big, bytes).unwrap();
        let e = MaskSection {
            file: Some(big),
            polygons: vec![],
        }
        .load((8, 6))
        .unwrap_err()
        .to_string();
        assert!(
            e.ends_with("big.pgm: the mask is 200000×200000 pixels but the frames are 8×6"),
            "{e}"
        );
        let e = MaskSection {
            file: Some(dir.path().join("missing.png")),
            polygons: vec![],
        }
        .load((8, 6))
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("mask.file:") && e.contains("cannot read the mask image"),
            "{e}"
        );
    }
}
