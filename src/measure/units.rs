//! Where every unit of the FOV is, what it sees and how it is corrected: built once from the
//! lens, the frame's readout and the calibration.

use super::grid::{tile_units, UnitGrid};
use crate::calibration::Calibration;
use crate::geometry::coordinates::{stereo, C64};
use crate::optics::{Lens, UnitTable};
use nalgebra::Vector3;

/// How a delivered frame maps onto the full sensor: a camera's region of interest and its
/// ReverseX / ReverseY readout mirroring. As in the GenICam SFNC, the image is mirrored first
/// and the ROI then taken from the mirrored image. The lens intrinsics and the calibration
/// refer to the unmirrored full sensor; the frame's pixels are read through this map, so that
/// every unit keeps its true view direction and its polarizers their physical angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Readout {
    /// Full sensor width, raw pixels.
    pub sensor_width: u32,
    /// Full sensor height, raw pixels.
    pub sensor_height: u32,
    /// ROI column offset in the (mirrored) full image, raw pixels, even.
    pub offset_x: u32,
    /// ROI row offset in the (mirrored) full image, raw pixels, even.
    pub offset_y: u32,
    /// The readout is mirrored left to right.
    pub reverse_x: bool,
    /// The readout is mirrored top to bottom.
    pub reverse_y: bool,
}

impl Readout {
    /// The full, unmirrored sensor of `width`×`height`.
    pub fn full(width: u32, height: u32) -> Self {
        Self {
            sensor_width: width,
            sensor_height: height,
            offset_x: 0,
            offset_y: 0,
            reverse_x: false,
            reverse_y: false,
        }
    }

    /// Where sensor unit (row, col) lands in a delivered frame of `width`×`height` raw pixels,
    /// if it lands inside it.
    pub fn delivered_unit(
        &self,
        row: u32,
        col: u32,
        width: u32,
        height: u32,
    ) -> Option<(u32, u32)> {
        let (ur, uc) = (self.sensor_height / 2, self.sensor_width / 2);
        if row >= ur || col >= uc {
            return None;
        }
        let fr = if self.reverse_y { ur - 1 - row } else { row };
        let fc = if self.reverse_x { uc - 1 - col } else { col };
        let r = fr.checked_sub(self.offset_y / 2)?;
        let c = fc.checked_sub(self.offset_x / 2)?;
        (r < height / 2 && c < width / 2).then_some((r, c))
    }

    /// Whether the readout mirrors the image.
    pub fn is_mirrored(&self) -> bool {
        self.reverse_x || self.reverse_y
    }

    /// A frame `img` delivered through this readout, laid out again as the full-sensor
    /// readout `target` delivers it (the same sensor, mirrored as `target` says, no region
    /// of interest). Sensor pixels outside this readout's region of interest read 0, dark, so
    /// they are no sky. For the offline tools, which read every frame in one geometry.
    pub fn relayout(
        &self,
        img: &crate::pixel::RawImage,
        target: &Readout,
    ) -> Result<crate::pixel::RawImage, ReadoutError> {
        let (w, h) = (self.sensor_width, self.sensor_height);
        if (target.sensor_width, target.sensor_height) != (w, h)
            || target.offset_x != 0
            || target.offset_y != 0
        {
            return Err(ReadoutError::Target {
                width: target.sensor_width,
                height: target.sensor_height,
                sensor_width: w,
                sensor_height: h,
            });
        }
        let outside = self.offset_x.checked_add(img.width).is_none_or(|x| x > w)
            || self.offset_y.checked_add(img.height).is_none_or(|y| y > h);
        if outside {
            return Err(ReadoutError::Roi {
                width: img.width,
                height: img.height,
                offset_x: self.offset_x,
                offset_y: self.offset_y,
                sensor_width: w,
                sensor_height: h,
            });
        }
        // The size is the caller's to bound (the offline tools take only the configured
        // sensor); here it must at least be a frame size of the format.
        img.format.buffer_len(w, h)?;
        let frame = img.as_frame()?;
        let values = frame.to_u16();
        let (wu, hu) = (w as usize, h as usize);
        let mut out = vec![0u16; wu * hu];
        for (y, row) in values.chunks_exact(img.width as usize).enumerate() {
            let fy = self.offset_y as usize + y;
            let sy = if self.reverse_y { hu - 1 - fy } else { fy };
            let ty = if target.reverse_y { hu - 1 - sy } else { sy };
            for (x, &v) in row.iter().enumerate() {
                let fx = self.offset_x as usize + x;
                let sx = if self.reverse_x { wu - 1 - fx } else { fx };
                let tx = if target.reverse_x { wu - 1 - sx } else { sx };
                out[ty * wu + tx] = v;
            }
        }
        Ok(crate::pixel::RawImage::from_u16(w, h, img.format, &out)?)
    }
}

/// Geometry and calibration of every unit in the FOV, built once at start-up.
#[derive(Debug, Clone)]
pub struct UnitGeometry {
    /// Sensor width in raw pixels.
    pub width: u32,
    /// Sensor height in raw pixels.
    pub height: u32,
    /// The lens.
    pub lens: Lens,
    /// Full FOV angle, degrees.
    pub fov_deg: f64,
    /// Unit rows.
    pub rows: Vec<u32>,
    /// Unit columns.
    pub cols: Vec<u32>,
    /// View directions in the camera frame.
    pub dirs: Vec<Vector3<f64>>,
    /// ζ in the camera frame.
    pub zeta: Vec<C64>,
    /// Per unit e^{2i·(arg ζ − image azimuth)}: the turn from image angles to ζ-plane angles
    /// (None for a rotationally symmetric lens, where it is 1).
    pub image_to_zeta: Option<Vec<C64>>,
    /// Folded per-unit corrections [F (row-major 3×4), g] (None: ideal sensor).
    pub correction: Option<Vec<[f32; 15]>>,
    /// Index of the first unit of every sensor tile after the first: units are stored tile by
    /// tile, and each tile is one cluster of the fit's cluster-robust covariance.
    pub tile_starts: Vec<usize>,
    /// The units in a dense grid, where [`intensity_gradients`] finds their neighbours.
    pub grid: UnitGrid,
    /// Where the per-frame loop splits the units between two threads (None: too few units, or
    /// halves whose cells interleave).
    pub split: Option<Split>,
    /// Units of the FOV left out because the static mask covers them.
    pub masked: usize,
}

/// A split of a [`UnitGeometry`]'s units into two halves at the start of a row of sensor
/// tiles: the halves hold disjoint bands of unit rows, so each fills its own contiguous part of
/// the intensity grid, and each begins a cluster of the fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Split {
    /// The first unit of the second half.
    pub unit: usize,
    /// The first grid cell of the half whose rows come later in the frame.
    pub cell: usize,
    /// The first half's rows come first in the frame (false: the readout is mirrored top to
    /// bottom, and the first half's rows come last).
    pub first_half_first: bool,
}

impl Split {
    /// The split at the tile row start in `row_starts` nearest the middle of the units at
    /// (`rows`, in `grid`), if both halves hold a quarter of them or more.
    fn find(rows: &[u32], grid: &UnitGrid, row_starts: &[usize]) -> Option<Self> {
        let n = rows.len();
        let &unit = row_starts.iter().min_by_key(|&&k| k.abs_diff(n / 2))?;
        if unit < n / 4 || n - unit < n / 4 {
            return None;
        }
        let range = |r: &[u32]| {
            r.iter()
                .fold((u32::MAX, 0), |(lo, hi), &x| (lo.min(x), hi.max(x)))
        };
        let ((a0, a1), (b0, b1)) = (range(&rows[..unit]), range(&rows[unit..]));
        let r0 = a0.min(b0);
        let row_cell = |r: u32| (r - r0) as usize * grid.stride + 2 * grid.stride;
        if a1 < b0 {
            Some(Self {
                unit,
                cell: row_cell(b0),
                first_half_first: true,
            })
        } else if b1 < a0 {
            Some(Self {
                unit,
                cell: row_cell(a0),
                first_half_first: false,
            })
        } else {
            None
        }
    }
}

/// Errors of laying a frame out in another readout ([`Readout::relayout`]).
#[derive(Debug, thiserror::Error)]
pub enum ReadoutError {
    /// The target is not the full sensor of this readout.
    #[error(
        "a readout of a {sensor_width}×{sensor_height} sensor cannot be laid out as a full {width}×{height} sensor"
    )]
    Target {
        /// Target sensor width.
        width: u32,
        /// Target sensor height.
        height: u32,
        /// This readout's sensor width.
        sensor_width: u32,
        /// This readout's sensor height.
        sensor_height: u32,
    },
    /// The region of interest does not lie on the sensor.
    #[error(
        "a {width}×{height} region of interest at +{offset_x}+{offset_y} does not lie on the {sensor_width}×{sensor_height} sensor"
    )]
    Roi {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Column offset.
        offset_x: u32,
        /// Row offset.
        offset_y: u32,
        /// Sensor width.
        sensor_width: u32,
        /// Sensor height.
        sensor_height: u32,
    },
    /// The frame or the sensor size is not a valid frame.
    #[error(transparent)]
    Pixel(#[from] crate::pixel::PixelError),
}

/// Errors of building the unit geometry.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// The lens or FOV is unusable.
    #[error(transparent)]
    Optics(#[from] crate::optics::OpticsError),
    /// A unit looks at the nadir.
    #[error(
        "unit ({row}, {col}) looks straight down the optical axis's opposite; the FOV is too wide"
    )]
    Nadir {
        /// Unit row.
        row: u32,
        /// Unit column.
        col: u32,
    },
    /// A calibrated unit's correction is singular.
    #[error("calibration of unit ({row}, {col}) has a singular polarizer matrix")]
    Singular {
        /// Unit row.
        row: u32,
        /// Unit column.
        col: u32,
    },
}

impl UnitGeometry {
    /// Builds the unit table for a sensor of `width`×`height` raw pixels.
    pub fn build(
        lens: &Lens,
        width: u32,
        height: u32,
        fov_deg: f64,
        calibration: Option<&Calibration>,
    ) -> Result<Self, GeometryError> {
        Self::build_with_readout(lens, width, height, fov_deg, calibration, None)
    }

    /// Builds the unit table for frames of `width`×`height` raw pixels read out of the full
    /// sensor through `readout` (None: the frame is the full sensor). `lens` and
    /// `calibration` refer to the full sensor; `rows` and `cols` address the delivered frame.
    pub fn build_with_readout(
        lens: &Lens,
        width: u32,
        height: u32,
        fov_deg: f64,
        calibration: Option<&Calibration>,
        readout: Option<&Readout>,
    ) -> Result<Self, GeometryError> {
        Self::build_masked(lens, width, height, fov_deg, calibration, readout, None)
    }

    /// [`UnitGeometry::build_with_readout`] without the units that `mask` (over the delivered
    /// frames) covers; they are counted in [`UnitGeometry::masked`].
    pub fn build_masked(
        lens: &Lens,
        width: u32,
        height: u32,
        fov_deg: f64,
        calibration: Option<&Calibration>,
        readout: Option<&Readout>,
        mask: Option<&super::SensorMask>,
    ) -> Result<Self, GeometryError> {
        let (tw, th) = readout
            .map(|r| (r.sensor_width, r.sensor_height))
            .unwrap_or((width, height));
        let mut table = UnitTable::build(lens, tw, th, fov_deg)?;
        let n = table.rays.len();
        // Tile by tile, each tile row-major: neighbours on the sky stay neighbours in memory.
        let t = tile_units(table.rays.iter().map(|r| (r.row, r.col)));
        table
            .rays
            .sort_by_key(|r| (r.row / t, r.col / t, r.row, r.col));
        let mut g = Self {
            width,
            height,
            lens: *lens,
            fov_deg,
            rows: Vec::with_capacity(n),
            cols: Vec::with_capacity(n),
            dirs: Vec::with_capacity(n),
            zeta: Vec::with_capacity(n),
            image_to_zeta: (!lens.is_rotationally_symmetric()).then(|| Vec::with_capacity(n)),
            correction: calibration.map(|_| Vec::with_capacity(n)),
            tile_starts: Vec::new(),
            grid: UnitGrid::default(),
            split: None,
            masked: 0,
        };
        let mut tile = None;
        let mut tile_row_starts = Vec::new();
        for ray in &table.rays {
            let (row, col) = match readout {
                None => (ray.row, ray.col),
                Some(r) => match r.delivered_unit(ray.row, ray.col, width, height) {
                    Some(rc) => rc,
                    // Outside the region of interest.
                    None => continue,
                },
            };
            if mask.is_some_and(|m| m.covers_unit(row, col)) {
                g.masked += 1;
                continue;
            }
            let z = stereo(&ray.dir).ok_or(GeometryError::Nadir {
                row: ray.row,
                col: ray.col,
            })?;
            let this_tile = (ray.row / t, ray.col / t);
            if tile.is_some_and(|p| p != this_tile) {
                g.tile_starts.push(g.rows.len());
            }
            if tile.is_some_and(|p: (u32, u32)| p.0 != this_tile.0) {
                tile_row_starts.push(g.rows.len());
            }
            tile = Some(this_tile);
            g.rows.push(row);
            g.cols.push(col);
            g.dirs.push(ray.dir);
            g.zeta.push(z);
            if let Some(t) = g.image_to_zeta.as_mut() {
                t.push(C64::from_polar(1.0, 2.0 * (z.arg() - ray.image_azimuth)));
            }
            if let (Some(cal), Some(c)) = (calibration, g.correction.as_mut()) {
                let f = cal
                    .get(ray.row, ray.col)
                    .fold()
                    .ok_or(GeometryError::Singular {
                        row: ray.row,
                        col: ray.col,
                    })?;
                let mut packed = [0f32; 15];
                for r in 0..3 {
                    for k in 0..4 {
                        packed[4 * r + k] = f.f[(r, k)] as f32;
                    }
                    packed[12 + r] = f.g[r] as f32;
                }
                c.push(packed);
            }
        }
        g.grid = UnitGrid::build(&g.rows, &g.cols);
        g.split = Split::find(&g.rows, &g.grid, &tile_row_starts);
        Ok(g)
    }

    /// Number of units in the FOV.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when no unit is in the FOV.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}
