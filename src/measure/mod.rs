//! From a raw mosaic to measured polarization: per polarization unit inside the FOV, the four
//! channels are read, corrected with the unit's calibration, turned into Stokes parameters and
//! tested (saturated, dark, weakly polarized). The survivors become the fit's input: their
//! stereographic coordinate and measured doubled E-vector angle in the camera's ζ-plane.

mod grid;
mod neighbourhood;
mod sky_mask;
mod static_mask;
pub mod sun_disc;
mod units;
mod vector;

pub use sky_mask::{
    apply_polarization_mask, apply_sky_mask, ModelShape, SkyMask, CLEAR_SKY_MIN_DOP,
};
pub use static_mask::{MaskError, SensorMask, MAX_MASK_POLYGONS, MAX_MASK_VERTICES};

pub use grid::{intensity_gradients, GradientScratch, UnitGrid, NEIGHBOUR_OFFSETS};
pub use units::{GeometryError, Readout, ReadoutError, Split, UnitGeometry};

use crate::geometry::coordinates::{levelling_rotation, stereo, transfer_axial, Tilt, C64};
use crate::parallel::Helper;
use crate::pixel::{RawFrame, UnitReader, UnitVisitor};
use crate::solver::FitData;
use crate::stokes::MosaicLayout;
use grid::gradient_at;

/// Why a unit inside the FOV was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Rejections {
    /// A channel at the sensor's maximum code.
    pub saturated: usize,
    /// Intensity below the dark floor (night, lens cap, an opaque occluder).
    pub dark: usize,
    /// Degree of polarization below the floor (cloud, haze, an occluder, a neutral point).
    pub low_dop: usize,
    /// Taken out by the sky mask as cloud: an AOP that disagrees with its neighbours'.
    pub cloud: usize,
    /// Taken out by the sky mask as an obstruction: far dimmer than the open sky.
    pub obstructed: usize,
    /// Hidden by the static mask of the vehicle's own parts.
    pub masked: usize,
    /// Beside a sharp change of brightness (the edge of a cloud, a leaf or a building): the
    /// brightness gradient read across it is not the one across the unit (see
    /// [`UnitFilter::edge_sigmas`]).
    pub edge: usize,
}

impl Rejections {
    /// Total rejected units.
    pub fn total(&self) -> usize {
        self.saturated
            + self.dark
            + self.low_dop
            + self.cloud
            + self.obstructed
            + self.masked
            + self.edge
    }
}

/// Thresholds of the unit tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitFilter {
    /// Smallest usable degree of polarization.
    pub dop_floor: f64,
    /// Smallest usable intensity s0, full scale.
    pub dark_floor: f64,
    /// Largest departure of the brightness from a quadratic along a row or a column of five
    /// units centred on a unit (its third and fourth differences over their noise, the
    /// sensor's temporal noise and the frame's own fixed pattern, as the square root of a χ²
    /// of two degrees of freedom; see `edge_departure` and `fixed_pattern`), before the unit
    /// is taken out as lying on an edge; 0 disables the test. A smooth sky's brightness (its curvature
    /// included, which adds the same to all four channels of a unit) leaves this at the noise;
    /// a sharp edge within two units makes it about as large as the step. There the gradient
    /// correction's central difference reads the step, not the sky across the unit, and its
    /// error turns into polarization of the edge's direction (see [`intensity_gradients`]).
    pub edge_sigmas: f64,
}

impl Default for UnitFilter {
    fn default() -> Self {
        Self {
            dop_floor: 0.02,
            dark_floor: 0.01,
            edge_sigmas: 4.0,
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
    /// Every fit unit's index in the unit geometry, as measured (in the camera frame, before
    /// levelling or the sky mask).
    pub used_unit: Vec<u32>,
    /// Every fit unit's intensity s0, full scale (see `used_unit`).
    pub used_s0: Vec<f32>,
    /// Every fit unit's degree of polarization (see `used_unit`).
    pub used_dop: Vec<f32>,
    /// Every fit unit's index among the brightness samples (see `used_unit`).
    pub used_bright: Vec<u32>,
    /// Rejected units with a weak polarization that are as dim as an obstruction, not as
    /// bright as the sky (set by the sky mask).
    pub low_dop_dim: usize,
    /// Scratch of the sky mask.
    mask_scratch: sky_mask::Scratch,
    /// Scratch of the brightness gradients.
    scratch: GradientScratch,
    /// The second half's units, measured on the helper thread, before they join the first's:
    /// apart from this struct's own buffers, on cache lines of its own, so that the two
    /// threads' pushes do not contend for the vectors' lengths.
    second: Box<Half>,
    /// The thread that measures the second half (serial: none).
    helper: Helper,
}

/// One half's results.
#[derive(Debug, Clone, Default)]
#[repr(align(128))]
struct Half {
    fit: FitData,
    bright_x: Vec<f64>,
    bright_y: Vec<f64>,
    bright_s0: Vec<f64>,
    rejected: Rejections,
    used_unit: Vec<u32>,
    used_s0: Vec<f32>,
    used_dop: Vec<f32>,
    used_bright: Vec<u32>,
}

/// Where one half's loop writes: the measurement's own buffers, or a [`Half`]'s.
struct Sink<'a> {
    fit: &'a mut FitData,
    bright_x: &'a mut Vec<f64>,
    bright_y: &'a mut Vec<f64>,
    bright_s0: &'a mut Vec<f64>,
    rejected: &'a mut Rejections,
    used_unit: &'a mut Vec<u32>,
    used_s0: &'a mut Vec<f32>,
    used_dop: &'a mut Vec<f32>,
    used_bright: &'a mut Vec<u32>,
}

impl Sink<'_> {
    /// Empties the buffers, keeping their allocations.
    fn clear(&mut self) {
        self.fit.clear();
        self.bright_x.clear();
        self.bright_y.clear();
        self.bright_s0.clear();
        *self.rejected = Rejections::default();
        self.used_unit.clear();
        self.used_s0.clear();
        self.used_dop.clear();
        self.used_bright.clear();
    }
}

impl Half {
    fn with_capacity(n: usize) -> Self {
        Self {
            fit: FitData::with_capacity(n),
            bright_x: Vec::with_capacity(n),
            bright_y: Vec::with_capacity(n),
            bright_s0: Vec::with_capacity(n),
            rejected: Rejections::default(),
            used_unit: Vec::with_capacity(n),
            used_s0: Vec::with_capacity(n),
            used_dop: Vec::with_capacity(n),
            used_bright: Vec::with_capacity(n),
        }
    }

    fn sink(&mut self) -> Sink<'_> {
        Sink {
            fit: &mut self.fit,
            bright_x: &mut self.bright_x,
            bright_y: &mut self.bright_y,
            bright_s0: &mut self.bright_s0,
            rejected: &mut self.rejected,
            used_unit: &mut self.used_unit,
            used_s0: &mut self.used_s0,
            used_dop: &mut self.used_dop,
            used_bright: &mut self.used_bright,
        }
    }

    fn clear(&mut self) {
        self.sink().clear();
    }
}

impl Measurement {
    /// Buffers for `n` units, measured on one thread.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            fit: FitData::with_capacity(n),
            bright_x: Vec::with_capacity(n),
            bright_y: Vec::with_capacity(n),
            bright_s0: Vec::with_capacity(n),
            rejected: Rejections::default(),
            used_unit: Vec::with_capacity(n),
            used_s0: Vec::with_capacity(n),
            used_dop: Vec::with_capacity(n),
            used_bright: Vec::with_capacity(n),
            low_dop_dim: 0,
            mask_scratch: sky_mask::Scratch::default(),
            scratch: GradientScratch::default(),
            second: Box::default(),
            helper: Helper::serial(),
        }
    }

    /// Buffers for `n` units, measured in two halves, the second on `helper`'s thread (when it
    /// has one). The results are the same as on one thread, bit for bit.
    pub fn with_helper(n: usize, helper: Helper) -> Self {
        let second = Box::new(if helper.is_parallel() {
            Half::with_capacity(n)
        } else {
            Half::default()
        });
        Self {
            second,
            helper,
            ..Self::with_capacity(n)
        }
    }

    fn clear(&mut self) {
        self.sink().clear();
        self.low_dop_dim = 0;
    }

    fn sink(&mut self) -> Sink<'_> {
        Sink {
            fit: &mut self.fit,
            bright_x: &mut self.bright_x,
            bright_y: &mut self.bright_y,
            bright_s0: &mut self.bright_s0,
            rejected: &mut self.rejected,
            used_unit: &mut self.used_unit,
            used_s0: &mut self.used_s0,
            used_dop: &mut self.used_dop,
            used_bright: &mut self.used_bright,
        }
    }

    /// The fit's input and the helper thread, for the fit's passes over the units.
    pub fn fit_and_helper(&mut self) -> (&FitData, &mut Helper) {
        (&self.fit, &mut self.helper)
    }

    /// The second half's results after the first's, and the intensity grid `s0` back to all
    /// NaN. The copies are split between this thread and the helper's (each column is a
    /// buffer of its own), and so is the grid's reset: on the frame's critical path, one
    /// thread alone would take about twice as long over the same megabytes.
    fn join_second(&mut self, s0: &mut [f64]) {
        let Measurement {
            fit,
            bright_x,
            bright_y,
            bright_s0,
            used_unit,
            used_s0,
            used_dop,
            used_bright,
            rejected,
            second,
            helper,
            ..
        } = self;
        let h = &**second;
        let bright_offset = bright_x.len() as u32;
        fit.mark_clusters_of(&h.fit);
        let FitData {
            x, y, mre, mim, w, ..
        } = fit;
        let (low, high) = s0.split_at_mut(s0.len() / 2);
        helper.join(
            || {
                x.extend_from_slice(&h.fit.x);
                y.extend_from_slice(&h.fit.y);
                mre.extend_from_slice(&h.fit.mre);
                mim.extend_from_slice(&h.fit.mim);
                used_unit.extend_from_slice(&h.used_unit);
                used_s0.extend_from_slice(&h.used_s0);
                low.fill(f64::NAN);
            },
            || {
                w.extend_from_slice(&h.fit.w);
                bright_x.extend_from_slice(&h.bright_x);
                bright_y.extend_from_slice(&h.bright_y);
                bright_s0.extend_from_slice(&h.bright_s0);
                used_dop.extend_from_slice(&h.used_dop);
                used_bright.extend(h.used_bright.iter().map(|&b| b + bright_offset));
                high.fill(f64::NAN);
            },
        );
        rejected.saturated += h.rejected.saturated;
        rejected.dark += h.rejected.dark;
        rejected.low_dop += h.rejected.low_dop;
        rejected.edge += h.rejected.edge;
    }

    /// Keeps the fit units whose flag in `flags` (one per fit unit, as measured) is set, with
    /// their records, in order: the fit's columns on this thread, the per-unit records on the
    /// helper's (each a buffer of its own).
    pub(crate) fn retain_units(&mut self, flags: &[bool]) {
        let Measurement {
            fit,
            used_unit,
            used_s0,
            used_dop,
            used_bright,
            helper,
            ..
        } = self;
        // Five columns and the cluster starts here, four records there.
        helper.join(
            || fit.retain_flagged(flags),
            || {
                retain_flagged(used_unit, flags);
                retain_flagged(used_s0, flags);
                retain_flagged(used_dop, flags);
                retain_flagged(used_bright, flags);
            },
        );
    }

    /// Keeps the brightness samples whose flag in `flags` is set, in order, and moves the fit
    /// units' brightness indices with them (`new_index` is scratch): two of the samples'
    /// columns on this thread, the third and the indices on the helper's.
    pub(crate) fn retain_bright(&mut self, flags: &[bool], new_index: &mut Vec<u32>) {
        let Measurement {
            bright_x,
            bright_y,
            bright_s0,
            used_bright,
            helper,
            ..
        } = self;
        helper.join(
            || {
                retain_flagged(bright_x, flags);
                retain_flagged(bright_y, flags);
            },
            || {
                retain_flagged(bright_s0, flags);
                new_index.clear();
                let mut j = 0u32;
                for &k in flags {
                    new_index.push(j);
                    j += u32::from(k);
                }
                for b in used_bright.iter_mut() {
                    *b = new_index[*b as usize];
                }
            },
        );
    }
}

/// Keeps the elements of `v` whose flag is set, in order. Without a branch on the flag: every
/// element is written at the next free place and the place moves on only for a kept one, so a
/// ragged mask (the units around broken cloud) costs no mispredictions.
pub(crate) fn retain_flagged<T: Copy>(v: &mut Vec<T>, flags: &[bool]) {
    debug_assert_eq!(v.len(), flags.len(), "one flag per element");
    let n = v.len().min(flags.len());
    let mut kept = 0;
    for i in 0..n {
        v[kept] = v[i];
        kept += usize::from(flags[i]);
    }
    v.truncate(kept);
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
        params: Params {
            geom,
            position_of,
            offsets: channel_offsets(layout),
            sign: layout.e_vector_sign,
            filter,
            variance: noise.variance_terms(max),
            max,
        },
        out,
    });
}

/// The per-frame loop, monomorphized per pixel format.
struct MeasureUnits<'a> {
    params: Params<'a>,
    out: &'a mut Measurement,
}

/// What every unit's measurement shares.
#[derive(Clone, Copy)]
struct Params<'a> {
    geom: &'a UnitGeometry,
    position_of: [usize; 4],
    offsets: [[f64; 2]; 4],
    sign: f64,
    filter: &'a UnitFilter,
    /// Pixel variance a·c + b (full scale).
    variance: (f64, f64),
    max: u16,
}

impl UnitVisitor for MeasureUnits<'_> {
    type Output = ();

    fn visit<R: UnitReader>(self, reader: R) {
        let Self { params, out } = self;
        let (geom, max) = (params.geom, params.max);
        let n = geom.len();
        let mut scratch = std::mem::take(&mut out.scratch);
        let split = geom.split.filter(|_| out.helper.is_parallel());
        // The intensity grid, then every unit from it: each in two halves where the units split.
        let (s0, edge_scratch) = scratch.parts(geom);
        match split {
            Some(sp) => {
                let (low, high) = s0.split_at_mut(sp.cell);
                let ((a, a_base), (b, b_base)) = if sp.first_half_first {
                    ((low, 0), (high, sp.cell))
                } else {
                    ((high, sp.cell), (low, 0))
                };
                out.helper.join(
                    || grid::fill(&reader, geom, 0..sp.unit, max, a, a_base),
                    || grid::fill(&reader, geom, sp.unit..n, max, b, b_base),
                );
            }
            None => grid::fill(&reader, geom, 0..n, max, s0, 0),
        }
        let grid_offsets = geom.grid.offsets();
        let fixed = if params.filter.edge_sigmas > 0.0 {
            let dark = params.filter.dark_floor;
            fixed_pattern(s0, geom, &grid_offsets, params.variance, dark, edge_scratch)
        } else {
            0.0
        };
        let pass = Pass {
            reader,
            s0_grid: s0,
            grid_offsets,
            fixed,
            params,
        };
        match split {
            Some(sp) => {
                let tiles = geom.tile_starts.partition_point(|&t| t < sp.unit);
                let (first_tiles, second_tiles) = geom.tile_starts.split_at(tiles);
                let Measurement { helper, second, .. } = out;
                second.clear();
                let second_sink = second.sink();
                let first_sink = Sink {
                    fit: &mut out.fit,
                    bright_x: &mut out.bright_x,
                    bright_y: &mut out.bright_y,
                    bright_s0: &mut out.bright_s0,
                    rejected: &mut out.rejected,
                    used_unit: &mut out.used_unit,
                    used_s0: &mut out.used_s0,
                    used_dop: &mut out.used_dop,
                    used_bright: &mut out.used_bright,
                };
                helper.join(
                    || pass.run(0..sp.unit, first_tiles, first_sink),
                    || pass.run(sp.unit..n, second_tiles, second_sink),
                );
                out.join_second(s0);
            }
            None => {
                pass.run(0..n, &geom.tile_starts, out.sink());
                s0.fill(f64::NAN);
            }
        }
        out.scratch = scratch;
    }
}

/// One pass over units, with what every unit shares.
struct Pass<'a, R> {
    reader: R,
    s0_grid: &'a [f64],
    grid_offsets: [usize; 16],
    /// The frame's fixed pattern, relative variance of a unit's s0 ([`fixed_pattern`]).
    fixed: f64,
    params: Params<'a>,
}

impl<R: UnitReader> Pass<'_, R> {
    /// Measures `units` into `out`, starting a cluster at each of `tiles` (tile starts, unit
    /// indices in `units`).
    fn run(&self, units: std::ops::Range<usize>, tiles: &[usize], mut out: Sink<'_>) {
        let Params {
            geom,
            position_of: [p0, p45, p90, p135],
            offsets,
            sign,
            filter,
            variance: (va, vb),
            max,
        } = self.params;
        let (reader, s0_grid, grid_offsets) = (&self.reader, self.s0_grid, &self.grid_offsets);
        let fixed = self.fixed;
        let scale = 1.0 / f64::from(max);
        let mut next_tile = tiles.iter().peekable();
        let dark = filter.dark_floor;
        let floor2 = filter.dop_floor * filter.dop_floor;
        let edge2 = filter.edge_sigmas * filter.edge_sigmas;
        let first_used = out.fit.len();
        let cells = &geom.grid.cell;
        let (rows, cols, zeta) = (&geom.rows, &geom.cols, &geom.zeta);
        // The results gather in a chunk on the stack and join the sink's columns a chunk at a
        // time (and at every cluster's start).
        let mut chunk = Chunk::new();
        for i in units {
            if next_tile.peek().is_some_and(|&&t| t == i) {
                next_tile.next();
                chunk.flush(&mut out);
                out.fit.mark_cluster();
            }
            if chunk.bright == CHUNK {
                chunk.flush(&mut out);
            }
            let q = reader.unit(rows[i], cols[i]);
            let saturated = q[0].max(q[1]).max(q[2].max(q[3])) >= max;
            // Each channel at the unit's centre (see `intensity_gradients`).
            let [gu, gv] = gradient_at(s0_grid, cells[i], grid_offsets);
            let at_centre = |k: usize, code: u16| {
                f64::from(code) * scale - 0.5 * (gu * offsets[k][0] + gv * offsets[k][1])
            };
            let (c0, c45, c90, c135) = (
                at_centre(0, q[p0]),
                at_centre(1, q[p45]),
                at_centre(2, q[p90]),
                at_centre(3, q[p135]),
            );
            // Stokes, with the unit's correction folded into F (3×4, row-major) and g.
            let correction = geom.correction.as_ref().map(|c| &c[i]);
            let (s0, s1, s2) = match correction {
                None => (0.5 * (c0 + c45 + c90 + c135), c0 - c90, c45 - c135),
                Some(f) => {
                    let row = |r: usize| {
                        f64::from(f[4 * r]) * c0
                            + f64::from(f[4 * r + 1]) * c45
                            + f64::from(f[4 * r + 2]) * c90
                            + f64::from(f[4 * r + 3]) * c135
                            + f64::from(f[12 + r])
                    };
                    (row(0), row(1), row(2))
                }
            };
            if s0 < dark {
                out.rejected.dark += 1;
                continue;
            }
            let z = zeta[i];
            let bright = chunk.push_bright(z.re, z.im, s0);
            if saturated {
                out.rejected.saturated += 1;
                continue;
            }
            // Beside an edge: the brightness departs from a quadratic across the five units by
            // more than edge_sigmas times its noise, temporal and fixed-pattern.
            if edge2 > 0.0 {
                let var = 0.5 * va * s0.max(0.0) + vb + fixed * s0 * s0;
                if edge_departure(s0_grid, cells[i], grid_offsets) > 70.0 * edge2 * var {
                    out.rejected.edge += 1;
                    continue;
                }
            }
            let pol2 = s1 * s1 + s2 * s2;
            if pol2 < floor2 * s0 * s0 || pol2 <= 0.0 {
                out.rejected.low_dop += 1;
                continue;
            }
            // The doubled E-vector, normalised with the weights below, out of this loop.
            let mut m = C64::new(s1, sign * s2);
            if let Some(t) = &geom.image_to_zeta {
                m *= t[i];
            }
            // The variances of s1, s2 and their covariance.
            let v = [c0, c45, c90, c135].map(|c| va * c.max(0.0) + vb);
            let (v11, v22, v12) = match correction {
                None => (v[0] + v[2], v[1] + v[3], 0.0),
                Some(f) => {
                    let cov = |a: usize, b: usize| {
                        let t = |k: usize| f64::from(f[4 * a + k]) * f64::from(f[4 * b + k]) * v[k];
                        t(0) + t(1) + t(2) + t(3)
                    };
                    (cov(1, 1), cov(2, 2), cov(1, 2))
                }
            };
            // ψ = ½·atan2(s2, s1): var ψ = (s2²·v11 + s1²·v22 − 2·s1·s2·v12) / (4·P⁴); the
            // numerator here, the weight 1/var ψ below.
            let spread = s2 * s2 * v11 + s1 * s1 * v22 - 2.0 * s1 * s2 * v12;
            chunk.push_fit(
                [z.re, z.im, m.re, m.im, spread, s0].map(|v| v as f32),
                i as u32,
                (out.bright_x.len() + bright) as u32,
            );
        }
        chunk.flush(&mut out);
        normalise(out.fit, first_used, out.used_s0, out.used_dop);
    }
}

/// Units of a pass whose results gather on the stack before they join the sink's columns.
const CHUNK: usize = 128;

/// A pass's results for up to [`CHUNK`] units, on the stack: appended to the sink's columns a
/// chunk at a time, which checks each column's capacity once a chunk instead of once a unit.
struct Chunk {
    /// The fit's x, y, doubled E-vector (re, im), weight numerator, and the unit's s0, as
    /// stored (f32).
    fit_cols: [[f32; CHUNK]; 6],
    /// The fit units' indices in the geometry.
    unit: [u32; CHUNK],
    /// The fit units' indices among the brightness samples.
    bright_index: [u32; CHUNK],
    /// The brightness samples' x, y and s0.
    bright_cols: [[f64; CHUNK]; 3],
    /// Fit units in the chunk.
    fit: usize,
    /// Brightness samples in the chunk (at least as many as fit units).
    bright: usize,
}

impl Chunk {
    fn new() -> Self {
        Self {
            fit_cols: [[0.0; CHUNK]; 6],
            unit: [0; CHUNK],
            bright_index: [0; CHUNK],
            bright_cols: [[0.0; CHUNK]; 3],
            fit: 0,
            bright: 0,
        }
    }

    /// Adds a brightness sample and returns its index in the chunk. The chunk must have room
    /// (`bright < CHUNK`).
    #[inline(always)]
    fn push_bright(&mut self, x: f64, y: f64, s0: f64) -> usize {
        let b = self.bright;
        let [bx, by, bs] = &mut self.bright_cols;
        (bx[b], by[b], bs[b]) = (x, y, s0);
        self.bright += 1;
        b
    }

    /// Adds a fit unit: its columns as stored, its index in the geometry and its brightness
    /// sample's index among the sink's samples once the chunk has joined them.
    #[inline(always)]
    fn push_fit(&mut self, cols: [f32; 6], unit: u32, bright: u32) {
        let k = self.fit;
        for (col, v) in self.fit_cols.iter_mut().zip(cols) {
            col[k] = v;
        }
        (self.unit[k], self.bright_index[k]) = (unit, bright);
        self.fit += 1;
    }

    /// Appends the chunk to `out`'s columns and empties it.
    fn flush(&mut self, out: &mut Sink<'_>) {
        let (f, b) = (self.fit, self.bright);
        let [x, y, mre, mim, w, s0] = &self.fit_cols;
        out.fit.x.extend_from_slice(&x[..f]);
        out.fit.y.extend_from_slice(&y[..f]);
        out.fit.mre.extend_from_slice(&mre[..f]);
        out.fit.mim.extend_from_slice(&mim[..f]);
        out.fit.w.extend_from_slice(&w[..f]);
        out.used_s0.extend_from_slice(&s0[..f]);
        out.used_unit.extend_from_slice(&self.unit[..f]);
        out.used_bright.extend_from_slice(&self.bright_index[..f]);
        let [bx, by, bs] = &self.bright_cols;
        out.bright_x.extend_from_slice(&bx[..b]);
        out.bright_y.extend_from_slice(&by[..b]);
        out.bright_s0.extend_from_slice(&bs[..b]);
        (self.fit, self.bright) = (0, 0);
    }
}

/// How far the brightness departs from a quadratic around the unit in `cell` of the intensity
/// grid `s0_grid`: along its row and its column of five units s(−2) … s(+2), the two
/// differences that vanish for any brightness quadratic across them, the third t3 = s(+2) −
/// s(−2) − 2·(s(+1) − s(−1)) and the fourth t4 = s(−2) + s(+2) − 4·(s(−1) + s(+1)) + 6·s(0),
/// as 70·(t3²/10 + t4²/70), the larger of the two axes. Over one unit's s0 variance σ² it is
/// 70·σ² times a χ² of two degrees of freedom (t3 and t4 are orthogonal, of variances 10σ² and
/// 70σ²). Both are needed: an edge that halves the next unit leaves t3 at zero and t4 at the
/// step. An axis with a neighbour missing (NaN) does not count; NaN when neither does.
#[inline(always)]
fn edge_departure(s0_grid: &[f64], cell: usize, offsets: &[usize; 16]) -> f64 {
    let at = |k: usize| s0_grid[cell.wrapping_add(offsets[k])];
    let own = s0_grid[cell];
    let q = |m2: f64, m1: f64, p1: f64, p2: f64| {
        let t3 = p2 - m2 - 2.0 * (p1 - m1);
        let t4 = m2 + p2 - 4.0 * (m1 + p1) + 6.0 * own;
        7.0 * t3 * t3 + t4 * t4
    };
    // NEIGHBOUR_OFFSETS: (0, ∓2) at 1 and 4, (0, ∓1) at 12 and 13; (∓2, 0) at 7 and 10,
    // (∓1, 0) at 14 and 15. f64::max ignores a NaN.
    q(at(1), at(12), at(13), at(4)).max(q(at(7), at(14), at(15), at(10)))
}

/// Units sampled for a frame's fixed pattern ([`fixed_pattern`]).
const FIXED_PATTERN_SAMPLES: usize = 2048;

/// The lower quartile of the larger of two independent χ² of two degrees of freedom,
/// 2·ln 2: the quantile the fixed-pattern estimate reads.
const QUARTILE_MAX_CHI2_2: f64 = std::f64::consts::LN_2 * 2.0;

/// The variance of a unit's s0 beyond the sensor's temporal noise, relative to s0², in this
/// frame: the pixels' gain differences (a few per cent on an uncalibrated sensor, ±10 % within
/// the paper's error bounds) make neighbouring units differ where the sky does not. From about
/// [`FIXED_PATTERN_SAMPLES`] units spread over `geom` (lit, their neighbours all there): the
/// lower quartile of [`edge_departure`]/70 less what the temporal noise (`variance`: a pixel's
/// a·c + b) gives at that quantile, over s0², at least 0. The lower quartile, not the median:
/// the sky's own edges (a broken cloud's texture) raise a sampled unit's departure, and they
/// may be half of the sample or more. `dark` is the dark floor; `sample` is scratch.
fn fixed_pattern(
    s0_grid: &[f64],
    geom: &UnitGeometry,
    offsets: &[usize; 16],
    (va, vb): (f64, f64),
    dark: f64,
    sample: &mut Vec<f64>,
) -> f64 {
    sample.clear();
    let step = (geom.len() / FIXED_PATTERN_SAMPLES).max(1);
    for &cell in geom.grid.cell.iter().step_by(step) {
        let s0 = s0_grid[cell];
        let q = edge_departure(s0_grid, cell, offsets);
        if s0 >= dark && q.is_finite() {
            let temporal = 0.5 * va * s0 + vb;
            sample.push((q / 70.0 - QUARTILE_MAX_CHI2_2 * temporal) / (s0 * s0));
        }
    }
    if sample.is_empty() {
        return 0.0;
    }
    let k = sample.len() / 4;
    let quartile = *sample.select_nth_unstable_by(k, f64::total_cmp).1;
    (quartile / QUARTILE_MAX_CHI2_2).max(0.0)
}

/// Turns the units from `first` on, as the loop leaves them (the doubled E-vector at the
/// length P of the linear polarization, the numerator of var ψ as the weight), into the fit's
/// input: a unit vector and 1/var ψ; and appends each one's degree of polarization P/s0 to
/// `dop` (`s0` holds the units' intensities, `dop` those before `first`). A loop of its own,
/// without branches or data-dependent stalls, vectorizes its square roots and divisions (four
/// lanes with AVX2, [`vector::normalise`]).
fn normalise(fit: &mut FitData, first: usize, s0: &[f32], dop: &mut Vec<f32>) {
    let n = fit.len();
    debug_assert_eq!(dop.len(), first, "one DOP per unit before the new ones");
    debug_assert_eq!(s0.len(), n, "one intensity per unit");
    dop.resize(n, 0.0);
    let FitData { mre, mim, w, .. } = fit;
    let first = first.min(n).min(s0.len());
    vector::normalise(vector::Polarizations {
        mre: &mut mre[first..],
        mim: &mut mim[first..],
        w: &mut w[first..],
        s0: &s0[first..],
        dop: &mut dop[first..],
    });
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
mod tests;
