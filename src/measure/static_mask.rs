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
    /// More polygons or vertices than a mask may have.
    #[error("{count} {what}, at most {max}")]
    TooMany {
        /// What is counted.
        what: &'static str,
        /// How many there are.
        count: usize,
        /// The most allowed.
        max: usize,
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

/// Most polygons `[mask] polygons` may list.
pub const MAX_MASK_POLYGONS: usize = 64;
/// Most vertices of all of `[mask] polygons` together: filling them costs about this many
/// operations a row of the frame.
pub const MAX_MASK_VERTICES: usize = 4096;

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
        if w == 0 || h == 0 {
            return Err(MaskError::Polygon {
                index: 0,
                reason: format!("the frame is {w}×{h} pixels"),
            });
        }
        if polygons.len() > MAX_MASK_POLYGONS {
            return Err(MaskError::TooMany {
                what: "polygons",
                count: polygons.len(),
                max: MAX_MASK_POLYGONS,
            });
        }
        let vertices: usize = polygons.iter().map(Vec::len).sum();
        if vertices > MAX_MASK_VERTICES {
            return Err(MaskError::TooMany {
                what: "vertices in all",
                count: vertices,
                max: MAX_MASK_VERTICES,
            });
        }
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
        let mut crossings = Vec::with_capacity(MAX_MASK_VERTICES);
        for p in polygons {
            // Row by row over the polygon's rows: where the row's line crosses the edges, and
            // the pixels between every other pair of crossings (the even-odd rule, exactly as
            // `inside_polygon` decides it for each pixel centre).
            let (v0, v1) = p
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &[_, v]| (a.min(v), b.max(v)));
            let (r0, r1) = (v0.ceil().max(0.0) as u32, (v1.floor() as u32).min(h - 1));
            for r in r0..=r1 {
                let y = f64::from(r);
                crossings.clear();
                let mut j = p.len() - 1;
                for i in 0..p.len() {
                    let ([xi, yi], [xj, yj]) = (p[i], p[j]);
                    if (yi > y) != (yj > y) {
                        crossings.push((xj - xi) * (y - yi) / (yj - yi) + xi);
                    }
                    j = i;
                }
                crossings.sort_unstable_by(f64::total_cmp);
                let row = &mut masked[r as usize * w as usize..][..w as usize];
                for pair in crossings.chunks_exact(2) {
                    // Centres c with pair[0] ≤ c < pair[1].
                    let c0 = pair[0].ceil().max(0.0);
                    let c1 = pair[1].ceil().min(f64::from(w));
                    if c0 < c1 {
                        row[c0 as usize..c1 as usize].fill(true);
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
#[cfg(test)]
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
        let many = vec![vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]; MAX_MASK_POLYGONS + 1];
        let e = SensorMask::from_polygons(&many, (8, 6)).unwrap_err();
        assert_eq!(e.to_string(), "65 polygons, at most 64");
        let ring = |n: usize| -> Vec<[f64; 2]> {
            (0..n)
                .map(|k| {
                    let a = k as f64 / n as f64 * std::f64::consts::TAU;
                    [3.5 + 3.0 * a.cos(), 2.5 + 2.0 * a.sin()]
                })
                .collect()
        };
        assert!(SensorMask::from_polygons(&[ring(MAX_MASK_VERTICES)], (8, 6)).is_ok());
        let e =
            SensorMask::from_polygons(&[ring(MAX_MASK_VERTICES - 2), ring(3)], (8, 6)).unwrap_err();
        assert_eq!(e.to_string(), "4097 vertices in all, at most 4096");
        let e = SensorMask::from_samples(4, 4, vec![false; 16], (8, 6)).unwrap_err();
        assert!(
            e.to_string().contains("4×4 pixels but the frames are 8×6"),
            "{e}"
        );
    }

    #[test]
    fn the_row_fill_masks_exactly_the_pixel_centres_the_even_odd_rule_puts_inside() {
        // Random polygons, self-intersecting ones among them, some with vertices on pixel
        // centres and edges along rows, on a frame they partly leave uncovered.
        let (w, h) = (40u32, 30u32);
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = |scale: f64| {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * scale
        };
        for case in 0..200 {
            let n = 3 + case % 9;
            let p: Vec<[f64; 2]> = (0..n)
                .map(|_| {
                    let (u, v) = (next(f64::from(w)) - 0.5, next(f64::from(h)) - 0.5);
                    if case % 3 == 0 {
                        [u.round().max(0.0), v.round().max(0.0)]
                    } else {
                        [u, v]
                    }
                })
                .collect();
            let m = SensorMask::from_polygons(std::slice::from_ref(&p), (w, h)).unwrap();
            for v in 0..h {
                for u in 0..w {
                    assert_eq!(
                        m.is_masked(u, v),
                        inside_polygon(&p, f64::from(u), f64::from(v)),
                        "case {case} pixel ({u}, {v}) of {p:?}"
                    );
                }
            }
        }
    }
}
