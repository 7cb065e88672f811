//! The brightness gradient across each unit, from its neighbours in a dense grid of the units'
//! intensities (see [`intensity_gradients`]).

use super::UnitGeometry;
use crate::pixel::UnitReader;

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
    let s0 = scratch.grid(geom);
    fill(reader, geom, 0..geom.len(), max, s0, 0);
    let offsets = geom.grid.offsets();
    grad.clear();
    grad.extend(geom.grid.cell.iter().map(|&c| gradient_at(s0, c, &offsets)));
    scratch.reset(geom);
}

/// The brightness gradient (∂s0/∂u, ∂s0/∂v) of the unit in `cell` of the intensity grid `s0`
/// (NaN: no usable unit there), whose neighbours at [`NEIGHBOUR_OFFSETS`] are `offsets` cells
/// away (see [`intensity_gradients`]).
#[inline(always)]
pub(super) fn gradient_at(s0: &[f64], cell: usize, offsets: &[usize; 16]) -> [f64; 2] {
    let at = |k: usize| s0[cell.wrapping_add(offsets[k])];
    // Over four pixels (two units) on either side, in three neighbouring rows (columns): a
    // sensor's pixel-to-pixel gain differences average out of the gradient, which the sky's
    // smooth brightness does not need finer. Where all six neighbours are usable (nearly
    // every unit) the sum is finite; a missing or saturated one makes it NaN, and the careful
    // path below takes the pairs that are there.
    let wide = |first: usize| {
        let (mut sum, mut count) = (0.0, 0);
        for k in first..first + 3 {
            let d = at(k + 3) - at(k);
            if d.is_finite() {
                sum += d;
                count += 1;
            }
        }
        (count > 0).then(|| sum / (8.0 * f64::from(count)))
    };
    let fast = |first: usize| {
        (at(first + 3) - at(first)
            + (at(first + 4) - at(first + 1))
            + (at(first + 5) - at(first + 2)))
            / 24.0
    };
    let own = s0[cell];
    let near = |lo: usize, hi: usize| {
        let (a, b) = (at(lo), at(hi));
        match (a.is_finite(), b.is_finite()) {
            (true, true) => (b - a) / 4.0,
            (false, true) if own.is_finite() => (b - own) / 2.0,
            (true, false) if own.is_finite() => (own - a) / 2.0,
            _ => 0.0,
        }
    };
    let gu = fast(0);
    let gu = if gu.is_finite() {
        gu
    } else {
        wide(0).unwrap_or_else(|| near(12, 13))
    };
    let gv = fast(6);
    let gv = if gv.is_finite() {
        gv
    } else {
        wide(6).unwrap_or_else(|| near(14, 15))
    };
    [gu, gv]
}

/// Scratch of [`intensity_gradients`]: the grid of the units' raw intensities. Between uses
/// every cell is NaN, whatever geometry used it last.
#[derive(Debug, Clone, Default)]
pub struct GradientScratch {
    s0: Vec<f64>,
    /// Scratch of the fixed-pattern estimate of the edge test: sampled units' departures.
    sample: Vec<f64>,
}

impl GradientScratch {
    /// A grid for `n` cells.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            s0: vec![f64::NAN; n],
            ..Self::default()
        }
    }

    /// The grid of `geom`'s units, all NaN, for [`fill`].
    pub(super) fn grid(&mut self, geom: &UnitGeometry) -> &mut [f64] {
        if self.s0.len() < geom.grid.cells {
            self.s0.resize(geom.grid.cells, f64::NAN);
        }
        &mut self.s0[..geom.grid.cells]
    }

    /// [`GradientScratch::grid`], with the fixed-pattern estimate's two buffers beside it.
    pub(super) fn parts(&mut self, geom: &UnitGeometry) -> (&mut [f64], &mut Vec<f64>) {
        if self.s0.len() < geom.grid.cells {
            self.s0.resize(geom.grid.cells, f64::NAN);
        }
        (&mut self.s0[..geom.grid.cells], &mut self.sample)
    }

    /// Back to all NaN after [`fill`] with `geom`.
    pub(super) fn reset(&mut self, geom: &UnitGeometry) {
        self.s0[..geom.grid.cells].fill(f64::NAN);
    }
}

/// The raw intensity of `geom`'s `units`, full scale (also with a calibration loaded: `skycompass
/// calibrate` fits the calibration to channels corrected with this same gradient), in their
/// cells of the grid, of which `s0` holds the cells from `base` on; NaN for a saturated unit.
pub(super) fn fill<R: UnitReader>(
    reader: &R,
    geom: &UnitGeometry,
    units: std::ops::Range<usize>,
    max: u16,
    s0: &mut [f64],
    base: usize,
) {
    let scale = 0.5 / f64::from(max.max(1));
    let (rows, cols, cells) = (
        &geom.rows[units.clone()],
        &geom.cols[units.clone()],
        &geom.grid.cell[units],
    );
    for ((&r, &c), &cell) in rows.iter().zip(cols).zip(cells) {
        let q = reader.unit(r, c);
        let saturated = q[0].max(q[1]).max(q[2].max(q[3])) >= max;
        s0[cell - base] = if saturated {
            f64::NAN
        } else {
            (f64::from(q[0]) + f64::from(q[1]) + f64::from(q[2]) + f64::from(q[3])) * scale
        };
    }
}

/// A dense grid over the units of a [`UnitGeometry`], with a margin of two cells on every
/// side: every unit's neighbours at [`NEIGHBOUR_OFFSETS`] lie at the same cell offsets, so
/// [`intensity_gradients`] finds them without a per-unit table, in a grid that stays in cache.
#[derive(Debug, Clone, Default)]
pub struct UnitGrid {
    /// Cells per grid row.
    pub stride: usize,
    /// Number of cells.
    pub cells: usize,
    /// Every unit's cell, in the geometry's unit order.
    pub cell: Vec<usize>,
}

impl UnitGrid {
    /// The grid over the units at (`rows`, `cols`).
    pub(super) fn build(rows: &[u32], cols: &[u32]) -> Self {
        let (Some(&r0), Some(&r1), Some(&c0), Some(&c1)) = (
            rows.iter().min(),
            rows.iter().max(),
            cols.iter().min(),
            cols.iter().max(),
        ) else {
            return Self::default();
        };
        let stride = (c1 - c0) as usize + 5;
        let cells = ((r1 - r0) as usize + 5) * stride;
        let cell = rows
            .iter()
            .zip(cols)
            .map(|(&r, &c)| (r - r0) as usize * stride + 2 * stride + (c - c0) as usize + 2)
            .collect();
        Self {
            stride,
            cells,
            cell,
        }
    }

    /// The cell offsets of [`NEIGHBOUR_OFFSETS`], as wrapping additions.
    pub(super) fn offsets(&self) -> [usize; 16] {
        NEIGHBOUR_OFFSETS.map(|(dr, dc)| (dr * self.stride as i64 + dc) as usize)
    }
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
pub(super) fn tile_units(table_rows: impl Iterator<Item = (u32, u32)>) -> u32 {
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
