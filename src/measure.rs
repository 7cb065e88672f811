//! From a raw mosaic to measured polarization: per polarization unit inside the FOV, the four
//! channels are read, corrected with the unit's calibration, turned into Stokes parameters and
//! tested (saturated, dark, weakly polarized). The survivors become the fit's input: their
//! stereographic coordinate and measured doubled E-vector angle in the camera's ζ-plane.

use crate::calibration::Calibration;
use crate::geometry::coordinates::{levelling_rotation, stereo, transfer_axial, Tilt, C64};
use crate::optics::{Lens, UnitTable};
use crate::pixel::{RawFrame, UnitReader, UnitVisitor};
use crate::solver::FitData;
use crate::stokes::MosaicLayout;
use nalgebra::Vector3;

/// Why a unit inside the FOV was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Rejections {
    /// A channel at the sensor's maximum code.
    pub saturated: usize,
    /// Intensity below the dark floor (night, lens cap, an opaque occluder).
    pub dark: usize,
    /// Degree of polarization below the floor (cloud, haze, an occluder, a neutral point).
    pub low_dop: usize,
}

impl Rejections {
    /// Total rejected units.
    pub fn total(&self) -> usize {
        self.saturated + self.dark + self.low_dop
    }
}

/// Thresholds of the unit tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitFilter {
    /// Smallest usable degree of polarization.
    pub dop_floor: f64,
    /// Smallest usable intensity s0, full scale.
    pub dark_floor: f64,
}

impl Default for UnitFilter {
    fn default() -> Self {
        Self {
            dop_floor: 0.02,
            dark_floor: 0.01,
        }
    }
}

/// The sensor's temporal noise, which sets how much each unit's measured AOP is worth in the
/// fit: shot noise, read noise and the quantisation of the frame's bit depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// Electrons at full scale (the full-well capacity at unity gain; divided by the linear
    /// analog gain when one is applied). Sets the shot noise.
    pub full_well_e: f64,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
}

impl Default for SensorNoise {
    /// The Sony IMX250MZR of the PHX050S-P at 0 dB gain: about 10,500 e⁻ full well and
    /// 2.5 e⁻ read noise.
    fn default() -> Self {
        Self {
            full_well_e: 10_500.0,
            read_noise_e: 2.5,
        }
    }
}

impl SensorNoise {
    /// Variance of a pixel reading `c` (full scale) = a·c + b, as (a, b), for a frame whose
    /// largest code is `max_code`.
    pub fn variance_terms(&self, max_code: u16) -> (f64, f64) {
        let fw = self.full_well_e.max(1.0);
        let q = 1.0 / f64::from(max_code.max(1));
        (1.0 / fw, (self.read_noise_e / fw).powi(2) + q * q / 12.0)
    }
}

/// Where each channel's pixel sits relative to its unit's centre, (Δu, Δv) in raw pixels, for
/// the channels [0°, 45°, 90°, 135°] under `layout`.
pub fn channel_offsets(layout: &MosaicLayout) -> [[f64; 2]; 4] {
    let mut out = [[0.0; 2]; 4];
    for (p, &c) in layout.channel_of_position.iter().enumerate() {
        out[c] = [(p % 2) as f64 - 0.5, (p / 2) as f64 - 0.5];
    }
    out
}

/// The sky's brightness gradient at every unit of `geom`, (∂s0/∂u, ∂s0/∂v) in full scale per
/// raw pixel, from the neighbouring units' intensities (central differences over two units on
/// either side in three rows; over the nearest units, or one-sided, at an edge or beside
/// saturated units; zero without a neighbour), into `grad`; `s0` is scratch.
///
/// The four polarizers of a unit sit one pixel apart and see four slightly different
/// directions: read as one point, the brightness gradient across the unit turns into spurious
/// polarization (the instantaneous-FOV error of division-of-focal-plane sensors), a heading
/// bias far above the noise near the sun and on binned sensors. To first order in the
/// gradients, a channel read at offset o from the centre carries ½·∇s0·o more than at the
/// centre — the gradients of s1 and s2 cancel in the diagonal pairs of the mosaic — so
/// subtracting that from every channel (see [`channel_offsets`]) removes the error, before the
/// calibration and with each pixel's own errors untouched.
///
/// The gradient is evaluated at every unit: on the binned frames of `tests/trust.rs`, a
/// lattice of every second unit shared by its neighbours already left a measurable heading
/// bias.
pub fn intensity_gradients<R: UnitReader>(
    reader: &R,
    geom: &UnitGeometry,
    max: u16,
    scratch: &mut GradientScratch,
    grad: &mut Vec<[f64; 2]>,
) {
    let GradientScratch { s0 } = scratch;
    let n = geom.len();
    let scale = 0.5 / f64::from(max.max(1));
    s0.clear();
    for i in 0..n {
        let q = reader.unit(geom.rows[i], geom.cols[i]);
        let saturated = q.iter().any(|&c| c >= max);
        // The raw intensity, also with a calibration loaded: `skycompass calibrate` fits the
        // calibration to channels corrected with this same gradient.
        s0.push(if saturated {
            f64::NAN
        } else {
            q.iter().map(|&c| f64::from(c)).sum::<f64>() * scale
        });
    }
    grad.clear();
    let at = |j: u32| -> Option<f64> { s0.get(j as usize).copied().filter(|v| v.is_finite()) };
    for (&own, nb) in s0.iter().zip(&geom.neighbours) {
        // Over four pixels (two units) on either side, in three neighbouring rows (columns):
        // a sensor's pixel-to-pixel gain differences average out of the gradient, which the
        // sky's smooth brightness does not need finer.
        let wide = |first: usize| {
            let (mut sum, mut count) = (0.0, 0);
            for k in first..first + 3 {
                if let (Some(lo), Some(hi)) = (at(nb[k]), at(nb[k + 3])) {
                    sum += hi - lo;
                    count += 1;
                }
            }
            (count > 0).then(|| sum / (8.0 * f64::from(count)))
        };
        let near = |lo: u32, hi: u32| match (at(lo), at(hi)) {
            (Some(a), Some(b)) => (b - a) / 4.0,
            (None, Some(b)) if own.is_finite() => (b - own) / 2.0,
            (Some(a), None) if own.is_finite() => (own - a) / 2.0,
            _ => 0.0,
        };
        let gu = wide(0).unwrap_or_else(|| near(nb[12], nb[13]));
        let gv = wide(6).unwrap_or_else(|| near(nb[14], nb[15]));
        grad.push([gu, gv]);
    }
}

/// Scratch buffers of [`intensity_gradients`].
#[derive(Debug, Clone, Default)]
pub struct GradientScratch {
    s0: Vec<f64>,
}

impl GradientScratch {
    /// Buffers for `n` units.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            s0: Vec::with_capacity(n),
        }
    }
}

/// The indices of the neighbours at [`NEIGHBOUR_OFFSETS`] of every unit at (`rows`, `cols`)
/// (`u32::MAX`: not in the table).
fn neighbour_table(rows: &[u32], cols: &[u32]) -> Vec<[u32; 16]> {
    let index: std::collections::HashMap<(u32, u32), u32> = rows
        .iter()
        .zip(cols)
        .enumerate()
        .map(|(i, (&r, &c))| ((r, c), i as u32))
        .collect();
    rows.iter()
        .zip(cols)
        .map(|(&r, &c)| {
            NEIGHBOUR_OFFSETS.map(|(dr, dc)| {
                let (r, c) = (i64::from(r) + dr, i64::from(c) + dc);
                match (u32::try_from(r), u32::try_from(c)) {
                    (Ok(r), Ok(c)) => index.get(&(r, c)).copied().unwrap_or(u32::MAX),
                    _ => u32::MAX,
                }
            })
        })
        .collect()
}

/// Offsets (Δrow, Δcol) of the neighbours [`intensity_gradients`] reads: two units left and
/// right in three rows, two up and down in three columns, then the four nearest.
pub const NEIGHBOUR_OFFSETS: [(i64, i64); 16] = [
    (-1, -2),
    (0, -2),
    (1, -2),
    (-1, 2),
    (0, 2),
    (1, 2),
    (-2, -1),
    (-2, 0),
    (-2, 1),
    (2, -1),
    (2, 0),
    (2, 1),
    (0, -1),
    (0, 1),
    (-1, 0),
    (1, 0),
];

/// Units per side of the square sensor tiles that group the units into the fit's clusters:
/// about six tiles across the FOV.
fn tile_units(table_rows: impl Iterator<Item = (u32, u32)>) -> u32 {
    let (mut r0, mut r1, mut c0, mut c1) = (u32::MAX, 0, u32::MAX, 0);
    for (r, c) in table_rows {
        r0 = r0.min(r);
        r1 = r1.max(r);
        c0 = c0.min(c);
        c1 = c1.max(c);
    }
    if r1 < r0 {
        return 1;
    }
    let extent = (r1 - r0).max(c1 - c0) + 1;
    extent.div_ceil(6).max(1)
}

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
    /// Indices of each unit's neighbours at [`NEIGHBOUR_OFFSETS`], which
    /// [`intensity_gradients`] reads (`u32::MAX`: not in the table).
    pub neighbours: Vec<[u32; 16]>,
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
            neighbours: Vec::new(),
        };
        let mut tile = None;
        for ray in &table.rays {
            let (row, col) = match readout {
                None => (ray.row, ray.col),
                Some(r) => match r.delivered_unit(ray.row, ray.col, width, height) {
                    Some(rc) => rc,
                    // Outside the region of interest.
                    None => continue,
                },
            };
            let z = stereo(&ray.dir).ok_or(GeometryError::Nadir {
                row: ray.row,
                col: ray.col,
            })?;
            let this_tile = (ray.row / t, ray.col / t);
            if tile.is_some_and(|p| p != this_tile) {
                g.tile_starts.push(g.rows.len());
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
        g.neighbours = neighbour_table(&g.rows, &g.cols);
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

/// Per-frame measurement buffers, allocated once and reused.
#[derive(Debug, Clone, Default)]
pub struct Measurement {
    /// Fit input: used units.
    pub fit: FitData,
    /// Brightness samples (every unit that is not dark): x, y of ζ in the fit frame and s0.
    pub bright_x: Vec<f64>,
    /// See `bright_x`.
    pub bright_y: Vec<f64>,
    /// See `bright_x`.
    pub bright_s0: Vec<f64>,
    /// Why units were rejected.
    pub rejected: Rejections,
    /// Scratch of the brightness gradients.
    scratch: GradientScratch,
    /// Every unit's brightness gradient (see [`intensity_gradients`]).
    pub gradient: Vec<[f64; 2]>,
}

impl Measurement {
    /// Buffers for `n` units.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            fit: FitData::with_capacity(n),
            bright_x: Vec::with_capacity(n),
            bright_y: Vec::with_capacity(n),
            bright_s0: Vec::with_capacity(n),
            rejected: Rejections::default(),
            scratch: GradientScratch::with_capacity(n),
            gradient: Vec::with_capacity(n),
        }
    }

    fn clear(&mut self) {
        self.fit.clear();
        self.bright_x.clear();
        self.bright_y.clear();
        self.bright_s0.clear();
        self.rejected = Rejections::default();
    }
}

/// Measures every unit of `geom` in `frame` into `out` (camera frame). The frame must have the
/// geometry's size; the caller checks.
/// Each used unit's weight is 1/σ² of its measured AOP under `noise`.
pub fn measure(
    frame: &RawFrame<'_>,
    geom: &UnitGeometry,
    layout: &MosaicLayout,
    filter: &UnitFilter,
    noise: &SensorNoise,
    out: &mut Measurement,
) {
    out.clear();
    let max = frame.format().max_value();
    // Position of each channel [0°, 45°, 90°, 135°] within the block.
    let mut position_of = [0usize; 4];
    for (p, &c) in layout.channel_of_position.iter().enumerate() {
        position_of[c] = p;
    }
    frame.dispatch(MeasureUnits {
        geom,
        position_of,
        offsets: channel_offsets(layout),
        sign: layout.e_vector_sign,
        filter,
        variance: noise.variance_terms(max),
        max,
        out,
    });
}

/// The per-frame loop, monomorphized per pixel format.
struct MeasureUnits<'a> {
    geom: &'a UnitGeometry,
    position_of: [usize; 4],
    offsets: [[f64; 2]; 4],
    sign: f64,
    filter: &'a UnitFilter,
    /// Pixel variance a·c + b (full scale).
    variance: (f64, f64),
    max: u16,
    out: &'a mut Measurement,
}

impl UnitVisitor for MeasureUnits<'_> {
    type Output = ();

    fn visit<R: UnitReader>(self, reader: R) {
        let Self {
            geom,
            position_of: [p0, p45, p90, p135],
            offsets,
            sign,
            filter,
            variance: (va, vb),
            max,
            out,
        } = self;
        let scale = 1.0 / f64::from(max);
        let mut scratch = std::mem::take(&mut out.scratch);
        let mut gradient = std::mem::take(&mut out.gradient);
        intensity_gradients(&reader, geom, max, &mut scratch, &mut gradient);
        let mut next_tile = geom.tile_starts.iter().peekable();
        let dark = filter.dark_floor;
        let floor2 = filter.dop_floor * filter.dop_floor;
        let n = geom.len();
        let rows = &geom.rows[..n];
        let cols = &geom.cols[..n];
        let zeta = &geom.zeta[..n];
        for i in 0..n {
            if next_tile.peek().is_some_and(|&&t| t == i) {
                next_tile.next();
                out.fit.mark_cluster();
            }
            let q = reader.unit(rows[i], cols[i]);
            let saturated = q[0].max(q[1]).max(q[2].max(q[3])) >= max;
            // Each channel at the unit's centre (see `intensity_gradients`).
            let [gu, gv] = gradient[i];
            let at_centre = |k: usize, code: u16| {
                f64::from(code) * scale - 0.5 * (gu * offsets[k][0] + gv * offsets[k][1])
            };
            let (c0, c45, c90, c135) = (
                at_centre(0, q[p0]),
                at_centre(1, q[p45]),
                at_centre(2, q[p90]),
                at_centre(3, q[p135]),
            );
            // Stokes and the variances of s1, s2 and their covariance.
            let v = [c0, c45, c90, c135].map(|c| va * c.max(0.0) + vb);
            let (s0, s1, s2, v11, v22, v12) = match &geom.correction {
                None => (
                    0.5 * (c0 + c45 + c90 + c135),
                    c0 - c90,
                    c45 - c135,
                    v[0] + v[2],
                    v[1] + v[3],
                    0.0,
                ),
                Some(c) => {
                    let f = &c[i];
                    let row = |r: usize| {
                        f64::from(f[4 * r]) * c0
                            + f64::from(f[4 * r + 1]) * c45
                            + f64::from(f[4 * r + 2]) * c90
                            + f64::from(f[4 * r + 3]) * c135
                            + f64::from(f[12 + r])
                    };
                    let cov = |a: usize, b: usize| {
                        (0..4)
                            .map(|k| f64::from(f[4 * a + k]) * f64::from(f[4 * b + k]) * v[k])
                            .sum::<f64>()
                    };
                    (row(0), row(1), row(2), cov(1, 1), cov(2, 2), cov(1, 2))
                }
            };
            if s0 < dark {
                out.rejected.dark += 1;
                continue;
            }
            let z = zeta[i];
            out.bright_x.push(z.re);
            out.bright_y.push(z.im);
            out.bright_s0.push(s0);
            if saturated {
                out.rejected.saturated += 1;
                continue;
            }
            let pol2 = s1 * s1 + s2 * s2;
            if pol2 < floor2 * s0 * s0 || pol2 <= 0.0 {
                out.rejected.low_dop += 1;
                continue;
            }
            let inv = 1.0 / pol2.sqrt();
            let mut m = C64::new(s1 * inv, sign * s2 * inv);
            if let Some(t) = &geom.image_to_zeta {
                m *= t[i];
            }
            // ψ = ½·atan2(s2, s1): var ψ = (s2²·v11 + s1²·v22 − 2·s1·s2·v12) / (4·P⁴).
            let var_psi =
                (s2 * s2 * v11 + s1 * s1 * v22 - 2.0 * s1 * s2 * v12) / (4.0 * pol2 * pol2);
            let w = if var_psi > 0.0 { 1.0 / var_psi } else { 0.0 };
            out.fit.push_weighted(z.re, z.im, m.re, m.im, w);
        }
        out.scratch = scratch;
        out.gradient = gradient;
    }
}

/// Rotates a measurement from the camera frame into the levelled frame (DESIGN.md §7): every
/// unit's view direction and measured E-vector (as a 3-D tangent vector), and the brightness
/// samples' positions. Units that would land at the nadir are dropped.
pub fn level(out: &mut Measurement, mount_yaw_offset_deg: f64, tilt: Tilt) {
    let r = levelling_rotation(mount_yaw_offset_deg, tilt);
    out.fit.retain_map(|x, y, mre, mim| {
        let d = crate::geometry::coordinates::inverse_stereo(C64::new(x, y));
        let (d2, m2) = transfer_axial(&r, &d, C64::new(mre, mim))?;
        let z2 = stereo(&d2)?;
        Some([z2.re, z2.im, m2.re, m2.im])
    });
    for i in 0..out.bright_x.len() {
        let d = crate::geometry::coordinates::inverse_stereo(C64::new(
            out.bright_x[i],
            out.bright_y[i],
        ));
        if let Some(z2) = stereo(&(r * d)) {
            out.bright_x[i] = z2.re;
            out.bright_y[i] = z2.im;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pixel::{PixelFormat, RawImage};
    use crate::stokes::AngleDirection;

    /// Centres of the 3×3-unit blocks that are saturated, dark and unpolarized.
    const BLOCKS: [(u32, u32); 3] = [(4, 5), (10, 14), (16, 24)];

    /// A 64×48 mosaic of light of DOP 0.4 whose polarizer angle ψ_pol grows by 1° per raw
    /// pixel column (each pixel at its own column, as on the sensor), except for a saturated,
    /// a dark and an unpolarized block of 3×3 units. Returns ψ_pol at every unit's centre.
    fn mosaic(format: PixelFormat, layout: &MosaicLayout) -> (RawImage, Vec<f64>) {
        let (w, h) = (64u32, 48u32);
        let max = f64::from(format.max_value());
        let mut px = vec![0u16; (w * h) as usize];
        let psi_at = |x: f64| (x - 40.0).to_radians();
        let mut psis = Vec::new();
        for r in 0..h / 2 {
            for c in 0..w / 2 {
                psis.push(psi_at(2.0 * f64::from(c) + 0.5));
                let near = |(br, bc): (u32, u32)| r.abs_diff(br) <= 1 && c.abs_diff(bc) <= 1;
                let (i, d) = if near(BLOCKS[0]) {
                    (3.0, 0.0) // saturates
                } else if near(BLOCKS[1]) {
                    (0.004, 0.4) // dark
                } else if near(BLOCKS[2]) {
                    (0.6, 0.0) // unpolarized
                } else {
                    (0.6, 0.4)
                };
                for (p, (dy, dx)) in [(0usize, 0usize), (0, 1), (1, 0), (1, 1)]
                    .into_iter()
                    .enumerate()
                {
                    let (x, y) = (2 * c as usize + dx, 2 * r as usize + dy);
                    let a = [0.0f64, 45.0, 90.0, 135.0][layout.channel_of_position[p]];
                    let psi = psi_at(x as f64);
                    let v = 0.5 * i * (1.0 + d * (2.0 * (psi - a.to_radians())).cos());
                    px[y * w as usize + x] = (v * max).round().min(max) as u16;
                }
            }
        }
        (RawImage::from_u16(w, h, format, &px).unwrap(), psis)
    }

    #[test]
    fn every_format_and_layout_measures_the_known_polarization() {
        let lens = Lens::Equidistant {
            f: 40.0,
            cx: 31.5,
            cy: 23.5,
        };
        let geom = UnitGeometry::build(&lens, 64, 48, 179.0, None).unwrap();
        assert_eq!(geom.len(), 32 * 24);
        for format in [
            PixelFormat::Mono8,
            PixelFormat::Mono12,
            PixelFormat::Mono12p,
            PixelFormat::Mono12Packed,
            PixelFormat::Mono16,
        ] {
            for (dir, rx, ry) in [
                (AngleDirection::CounterClockwise, false, false),
                (AngleDirection::CounterClockwise, true, false),
                (AngleDirection::Clockwise, false, true),
            ] {
                let layout = MosaicLayout::new(dir, rx, ry);
                let (img, psis) = mosaic(format, &layout);
                let frame = img.as_frame().unwrap();
                let mut m = Measurement::with_capacity(geom.len());
                measure(
                    &frame,
                    &geom,
                    &layout,
                    &UnitFilter::default(),
                    &SensorNoise::default(),
                    &mut m,
                );
                // Each block's centre is rejected for its reason (its edges may be too: they
                // read pixels of the blocks' neighbours, and the neighbours theirs).
                let r = m.rejected;
                assert!(
                    r.saturated >= 1 && r.dark >= 1 && r.low_dop >= 1,
                    "{format:?}: {r:?}"
                );
                assert_eq!(m.fit.len() + r.total(), geom.len(), "{format:?}");
                let used: std::collections::HashMap<(u64, u64), usize> = (0..m.fit.len())
                    .map(|k| ((m.fit.x[k].to_bits(), m.fit.y[k].to_bits()), k))
                    .collect();
                // The used units' measured ψ_C = sign·ψ_pol at the unit's centre, away from
                // the frame's edge and the blocks.
                let tol = if format == PixelFormat::Mono8 {
                    1.5
                } else {
                    0.05
                };
                for i in 0..geom.len() {
                    let (r, c) = (geom.rows[i], geom.cols[i]);
                    let k = used.get(&(geom.zeta[i].re.to_bits(), geom.zeta[i].im.to_bits()));
                    if BLOCKS.contains(&(r, c)) {
                        assert!(k.is_none(), "{format:?}: block centre ({r}, {c}) was used");
                    }
                    let edge = r == 0 || c == 0 || r == 23 || c == 31;
                    let near = BLOCKS
                        .iter()
                        .any(|&(br, bc)| r.abs_diff(br) <= 3 && c.abs_diff(bc) <= 3);
                    if edge || near {
                        continue;
                    }
                    let k = *k.unwrap_or_else(|| panic!("{format:?}: unit ({r}, {c}) unused"));
                    let got = 0.5 * m.fit.mim[k].atan2(m.fit.mre[k]);
                    let want = layout.e_vector_sign * psis[(r * 32 + c) as usize];
                    let err = crate::geometry::angles::wrap_axial(got - want).to_degrees();
                    assert!(
                        err.abs() < tol,
                        "{format:?} {dir:?} unit ({r}, {c}): {err}°"
                    );
                }
            }
        }
    }

    /// DESIGN.md §4 forms the Stokes parameters from a unit's four pixels as they are. The four
    /// polarizers sit one pixel apart, so a brightness gradient across the unit reads as
    /// polarization: here 2 % of the centre's brightness per pixel turns light of DOP 0.3 at
    /// 20° by more than half a degree. With each channel brought to the unit's centre by the
    /// neighbours' brightness gradient, it is measured exactly.
    #[test]
    fn a_brightness_gradient_across_a_unit_is_not_read_as_polarization() {
        let (w, h) = (64u32, 48u32);
        let format = PixelFormat::Mono16;
        let max = f64::from(format.max_value());
        let layout = MosaicLayout::default();
        let psi = 20f64.to_radians();
        let intensity = |x: f64, y: f64| 0.3 * (1.0 + 0.02 * (x - 32.0) + 0.005 * (y - 24.0));
        let mut px = vec![0u16; (w * h) as usize];
        for y in 0..h as usize {
            for x in 0..w as usize {
                let p = (y % 2) * 2 + x % 2;
                let a = [0.0f64, 45.0, 90.0, 135.0][layout.channel_of_position[p]].to_radians();
                let i = intensity(x as f64, y as f64);
                let v = 0.5 * i * (1.0 + 0.3 * (2.0 * (psi - a)).cos());
                px[y * w as usize + x] = (v * max).round() as u16;
            }
        }
        let img = RawImage::from_u16(w, h, format, &px).unwrap();
        let lens = Lens::Equidistant {
            f: 40.0,
            cx: 31.5,
            cy: 23.5,
        };
        let geom = UnitGeometry::build(&lens, w, h, 179.0, None).unwrap();
        let mut m = Measurement::with_capacity(geom.len());
        let frame = img.as_frame().unwrap();
        let noise = SensorNoise::default();
        measure(
            &frame,
            &geom,
            &layout,
            &UnitFilter::default(),
            &noise,
            &mut m,
        );
        assert_eq!(m.fit.len(), geom.len());
        let want = layout.e_vector_sign * psi;
        let mut worst = 0f64;
        let mut worst_naive = 0f64;
        for i in 0..geom.len() {
            let (r, c) = (geom.rows[i], geom.cols[i]);
            if r == 0 || c == 0 || r == h / 2 - 1 || c == w / 2 - 1 {
                continue;
            }
            let k = (0..m.fit.len())
                .find(|&k| m.fit.x[k] == geom.zeta[i].re && m.fit.y[k] == geom.zeta[i].im)
                .unwrap();
            let got = 0.5 * m.fit.mim[k].atan2(m.fit.mre[k]);
            worst = worst.max(
                crate::geometry::angles::wrap_axial(got - want)
                    .to_degrees()
                    .abs(),
            );
            // The four pixels as they are.
            let q = layout.to_channels(frame.unit(r, c)).map(f64::from);
            let naive = 0.5 * (layout.e_vector_sign * (q[1] - q[3])).atan2(q[0] - q[2]);
            worst_naive = worst_naive.max(
                crate::geometry::angles::wrap_axial(naive - want)
                    .to_degrees()
                    .abs(),
            );
        }
        assert!(worst < 0.05, "at the centre: {worst}°");
        assert!(worst_naive > 0.5, "as they are: {worst_naive}°");
    }
}
