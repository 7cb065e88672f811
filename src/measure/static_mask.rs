//! The static mask of the vehicle's own parts in view (a roof bar, an antenna): a set of
//! pixels of the delivered frames that never show the sky. A unit with any of its four pixels
//! masked is left out of the unit geometry, so it is never measured.

/// A per-pixel mask of the frames as delivered (`width`×`height` raw pixels).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorMask {
    /// Frame width, raw pixels.
    pub width: u32,
    /// Frame height, raw pixels.
    pub height: u32,
    /// Row-major, true = masked.
    masked: Vec<bool>,
}

/// Why a mask could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MaskError {
    /// The mask's size is not the frames'.
    #[error(
        "the mask is {width}×{height} pixels but the frames are {expected_width}×{expected_height}"
    )]
    Size {
        /// Mask width.
        width: u32,
        /// Mask height.
        height: u32,
        /// Frame width.
        expected_width: u32,
        /// Frame height.
        expected_height: u32,
    },
    /// A polygon is unusable.
    #[error("polygon {index}: {reason}")]
    Polygon {
        /// Which polygon (from 0).
        index: usize,
        /// Why.
        reason: String,
    },
}

impl SensorMask {
    /// A mask from an image's samples (row-major, `width`×`height`, nonzero = masked), for
    /// frames of `frame` = (width, height).
    pub fn from_samples(
        width: u32,
        height: u32,
        samples: impl IntoIterator<Item = bool>,
        frame: (u32, u32),
    ) -> Result<Self, MaskError> {
        if (width, height) != frame {
            return Err(MaskError::Size {
                width,
                height,
                expected_width: frame.0,
                expected_height: frame.1,
            });
        }
        let masked: Vec<bool> = samples.into_iter().collect();
        if masked.len() != width as usize * height as usize {
            return Err(MaskError::Size {
                width,
                height,
                expected_width: frame.0,
                expected_height: frame.1,
            });
        }
        Ok(Self {
            width,
            height,
            masked,
        })
    }

    /// A mask of the pixels whose centres (u, v) = (column, row) lie inside any of `polygons`
    /// (vertices in raw pixels of the delivered frame, at least 3 each, inside the frame's
    /// bounds [−0.5, width − 0.5] × [−0.5, height − 0.5]).
    pub fn from_polygons(polygons: &[Vec<[f64; 2]>], frame: (u32, u32)) -> Result<Self, MaskError> {
        let (w, h) = frame;
        for (index, p) in polygons.iter().enumerate() {
            if p.len() < 3 {
                return Err(MaskError::Polygon {
                    index,
                    reason: format!("{} vertices, at least 3 needed", p.len()),
                });
            }
            for &[u, v] in p {
                let inside = u.is_finite()
                    && v.is_finite()
                    && (-0.5..=f64::from(w) - 0.5).contains(&u)
                    && (-0.5..=f64::from(h) - 0.5).contains(&v);
                if !inside {
                    return Err(MaskError::Polygon {
                        index,
                        reason: format!(
                            "vertex ({u}, {v}) is not on the {w}×{h} frame (pixel centres from \
                             0 to {} and {})",
                            w.saturating_sub(1),
                            h.saturating_sub(1)
                        ),
                    });
                }
            }
        }
        let mut masked = vec![false; w as usize * h as usize];
        for p in polygons {
            // Only the polygon's bounding box is scanned.
            let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for &[u, v] in p {
                u0 = u0.min(u);
                u1 = u1.max(u);
                v0 = v0.min(v);
                v1 = v1.max(v);
            }
            let (c0, c1) = (u0.ceil().max(0.0) as u32, (u1.floor() as u32).min(w - 1));
            let (r0, r1) = (v0.ceil().max(0.0) as u32, (v1.floor() as u32).min(h - 1));
            for r in r0..=r1 {
                for c in c0..=c1 {
                    if inside_polygon(p, f64::from(c), f64::from(r)) {
                        masked[r as usize * w as usize + c as usize] = true;
                    }
                }
            }
        }
        Ok(Self {
            width: w,
            height: h,
            masked,
        })
    }

    /// Whether the pixel (column `u`, row `v`) is masked (pixels off the frame are not).
    pub fn is_masked(&self, u: u32, v: u32) -> bool {
        u < self.width
            && v < self.height
            && self.masked[v as usize * self.width as usize + u as usize]
    }

    /// Whether any of the four pixels of unit (`row`, `col`) is masked.
    pub fn covers_unit(&self, row: u32, col: u32) -> bool {
        let (u, v) = (2 * col, 2 * row);
        self.is_masked(u, v)
            || self.is_masked(u + 1, v)
            || self.is_masked(u, v + 1)
            || self.is_masked(u + 1, v + 1)
    }

    /// The pixels masked in either mask (of the same size; `other`'s pixels off this one's
    /// frame are ignored).
    pub fn union(&self, other: &SensorMask) -> SensorMask {
        let mut out = self.clone();
        for v in 0..self.height {
            for u in 0..self.width {
                if other.is_masked(u, v) {
                    out.masked[v as usize * self.width as usize + u as usize] = true;
                }
            }
        }
        out
    }

    /// Number of masked pixels.
    pub fn count(&self) -> usize {
        self.masked.iter().filter(|&&m| m).count()
    }
}

/// Even-odd rule: whether (x, y) lies inside the polygon `p`.
fn inside_polygon(p: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut inside = false;
    let mut j = p.len() - 1;
    for i in 0..p.len() {
        let ([xi, yi], [xj, yj]) = (p[i], p[j]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_polygon_masks_the_pixels_inside_it_and_bad_ones_are_refused() {
        let m = SensorMask::from_polygons(
            &[vec![[1.5, 1.5], [5.5, 1.5], [5.5, 3.5], [1.5, 3.5]]],
            (8, 6),
        )
        .unwrap();
        assert_eq!(m.count(), 4 * 2);
        assert!(m.is_masked(2, 2) && !m.is_masked(1, 1) && !m.is_masked(6, 2));
        assert!(m.covers_unit(1, 1) && !m.covers_unit(0, 3));
        let e = SensorMask::from_polygons(&[vec![[0.0, 0.0], [1.0, 1.0]]], (8, 6)).unwrap_err();
        assert!(e.to_string().contains("polygon 0: 2 vertices"), "{e}");
        let e = SensorMask::from_polygons(&[vec![[0.0, 0.0], [9.0, 1.0], [1.0, 2.0]]], (8, 6))
            .unwrap_err();
        assert!(e.to_string().contains("not on the 8×6 frame"), "{e}");
        let e = SensorMask::from_samples(4, 4, vec![false; 16], (8, 6)).unwrap_err();
        assert!(
            e.to_string().contains("4×4 pixels but the frames are 8×6"),
            "{e}"
        );
    }
}
