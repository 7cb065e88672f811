//! Per-unit values summed over every unit's 3 × 3 neighbourhood on the unit grid, and per-unit
//! maps, in the measurement's two halves on two threads where the geometry splits them.
//!
//! The sums are separable: along the rows, then along the columns, each pass a run of
//! vectorised adds over the grid with no per-unit loop over neighbours. The halves split at the
//! start of a row of sensor tiles, so each holds a band of whole grid rows: a thread scatters
//! its units into its band and sums its rows, and after both are done it sums its band's
//! columns, reading the row sums of the band next to it at the boundary. Every cell's sum is
//! the same three additions in the same order either way, so the result does not depend on the
//! threads (`two_threads_sum_what_one_thread_does_bit_for_bit`).

use super::{Measurement, UnitGeometry, UnitGrid};
use crate::parallel::Helper;
use std::ops::Range;

/// The fit units and the grid cells of one half.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Band {
    /// Fit units (indices into the measurement's records).
    pub units: Range<usize>,
    /// Grid cells that hold them (whole rows).
    pub cells: Range<usize>,
}

/// The fit units in one band, or in two that run on two threads.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Bands(pub Band, pub Option<Band>);

impl Bands {
    /// All `n` fit units in one band of all of `grid`.
    pub fn one(n: usize, grid: &UnitGrid) -> Self {
        Bands(
            Band {
                units: 0..n,
                cells: 0..grid.cells,
            },
            None,
        )
    }

    /// The halves of `m`'s fit units over `geom`: two where the geometry splits its units, `m`
    /// has a helper thread and its records are in the geometry's order across the split;
    /// else one.
    pub fn of(m: &Measurement, geom: &UnitGeometry) -> Self {
        let (n, cells) = (m.used_unit.len(), geom.grid.cells);
        let whole = Self::one(n, &geom.grid);
        let Some(sp) = geom.split.filter(|_| m.helper.is_parallel()) else {
            return whole;
        };
        let k = m.used_unit.partition_point(|&u| (u as usize) < sp.unit);
        let ordered = m.used_unit[..k].iter().all(|&u| (u as usize) < sp.unit)
            && m.used_unit[k..].iter().all(|&u| (u as usize) >= sp.unit);
        if !ordered || sp.cell > cells || k == 0 || k == n {
            return whole;
        }
        let (first, second) = if sp.first_half_first {
            (0..sp.cell, sp.cell..cells)
        } else {
            (sp.cell..cells, 0..sp.cell)
        };
        Bands(
            Band {
                units: 0..k,
                cells: first,
            },
            Some(Band {
                units: k..n,
                cells: second,
            }),
        )
    }

    /// Fit units in all.
    fn units(&self) -> usize {
        self.1.as_ref().unwrap_or(&self.0).units.end
    }
}

/// Buffers of [`neighbourhood_sums`], reused from frame to frame.
#[derive(Debug, Clone, Default)]
pub(super) struct SumScratch {
    /// The cells' values before the sums.
    grid: Vec<f32>,
    /// The sums along the rows.
    rows: Vec<f32>,
    /// Every cell's 3 × 3 neighbourhood sums, `channels` a cell.
    pub sums: Vec<f32>,
}

/// Where a measurement's fit units lie: their bands, and the grid and every unit's cell in it.
pub(super) struct UnitCells<'a, C: Fn(usize) -> usize + Sync> {
    /// The bands the passes run in.
    pub bands: Bands,
    /// The unit grid.
    pub grid: &'a UnitGrid,
    /// Fit unit k's grid cell.
    pub cell: C,
}

/// The fit units `used_unit` (their units of `geom`) in `bands`, each at its grid cell.
pub(super) fn unit_cells<'a>(
    used_unit: &'a [u32],
    bands: Bands,
    geom: &'a UnitGeometry,
) -> UnitCells<'a, impl Fn(usize) -> usize + Sync + 'a> {
    let cell_of = &geom.grid.cell;
    UnitCells {
        bands,
        grid: &geom.grid,
        cell: move |k: usize| cell_of[used_unit[k] as usize],
    }
}

/// Sums the values `fill(k, cell)` writes for every fit unit k (`channels` of them, into a
/// zeroed cell) over every unit's 3 × 3 neighbourhood of `at.grid`, into `sc.sums` (`channels`
/// a cell; read unit k's at `channels · cell(k)`). The two bands run on `helper`'s two threads.
pub(super) fn neighbourhood_sums<C: Fn(usize) -> usize + Sync>(
    helper: &mut Helper,
    at: &UnitCells<'_, C>,
    channels: usize,
    fill: &(impl Fn(usize, &mut [f32]) + Sync),
    sc: &mut SumScratch,
) {
    let (bands, grid, cell) = (&at.bands, at.grid, &at.cell);
    let len = grid.cells * channels;
    let stride = grid.stride;
    for b in [&mut sc.grid, &mut sc.rows, &mut sc.sums] {
        b.resize(len, 0.0);
    }
    // Scatter and row sums, band by band.
    let rows_of = |units: Range<usize>, cells: Range<usize>, grid: &mut [f32], rows: &mut [f32]| {
        grid.fill(0.0);
        let base = cells.start;
        for k in units {
            let c = (cell(k) - base) * channels;
            fill(k, &mut grid[c..c + channels]);
        }
        row_sums(grid, rows, channels);
    };
    match bands {
        Bands(a, Some(b)) => {
            let (ga, gb) = split_bands(&mut sc.grid, a, b, channels);
            let (ra, rb) = split_bands(&mut sc.rows, a, b, channels);
            helper.join(
                || rows_of(a.units.clone(), a.cells.clone(), ga, ra),
                || rows_of(b.units.clone(), b.cells.clone(), gb, rb),
            );
            let rows = &sc.rows;
            let (sa, sb) = split_bands(&mut sc.sums, a, b, channels);
            helper.join(
                || column_sums(rows, sa, a.cells.start, channels, stride),
                || column_sums(rows, sb, b.cells.start, channels, stride),
            );
        }
        Bands(a, None) => {
            rows_of(a.units.clone(), a.cells.clone(), &mut sc.grid, &mut sc.rows);
            column_sums(&sc.rows, &mut sc.sums, 0, channels, stride);
        }
    }
}

/// Sets `out` to one value per fit unit (from `init`), then calls `f(units, part)` for each
/// band's fit units with its part of `out`, the two bands on `helper`'s two threads: for loops
/// over the measurement's columns that the compiler vectorizes.
pub(super) fn map_bands<T: Send + Clone>(
    helper: &mut Helper,
    bands: &Bands,
    out: &mut Vec<T>,
    init: T,
    f: &(impl Fn(Range<usize>, &mut [T]) + Sync),
) {
    let n = bands.units();
    out.clear();
    out.resize(n, init);
    match bands {
        Bands(a, Some(b)) => {
            let (oa, ob) = out.split_at_mut(a.units.end);
            helper.join(|| f(a.units.clone(), oa), || f(b.units.clone(), ob));
        }
        Bands(_, None) => f(0..n, out),
    }
}

/// The parts of `buf` (`channels` a cell) that hold the bands `a` and `b`, in that order.
fn split_bands<'a>(
    buf: &'a mut [f32],
    a: &Band,
    b: &Band,
    channels: usize,
) -> (&'a mut [f32], &'a mut [f32]) {
    if a.cells.start <= b.cells.start {
        let (x, y) = buf.split_at_mut(a.cells.end * channels);
        (x, y)
    } else {
        let (y, x) = buf.split_at_mut(b.cells.end * channels);
        (x, y)
    }
}

/// `rows[i]` = the sum of cell i and its left and right neighbours, channel by channel, for a
/// band of whole grid rows; the band's first and last cell (margin cells, no unit's
/// neighbours) get 0.
fn row_sums(grid: &[f32], rows: &mut [f32], channels: usize) {
    let (len, h) = (grid.len(), channels);
    if len < 2 * h {
        rows.fill(0.0);
        return;
    }
    rows[..h].fill(0.0);
    rows[len - h..].fill(0.0);
    // Three shifted slices added element by element: the compiler vectorizes these.
    for (o, ((a, b), c)) in rows[h..len - h]
        .iter_mut()
        .zip(grid.iter().zip(&grid[h..]).zip(&grid[2 * h..]))
    {
        *o = a + b + c;
    }
}

/// `sums[i]` = the row sums of cell `base + i` and of the cells above and below it (in `rows`,
/// the whole grid's), for a band of cells starting at cell `base`; cells of the grid's first
/// and last row get 0.
fn column_sums(rows: &[f32], sums: &mut [f32], base: usize, channels: usize, stride: usize) {
    let v = stride * channels;
    let start = base * channels;
    let end = start + sums.len();
    // The band's cells whose rows above and below exist.
    let lo = start.max(v).min(end);
    let hi = end.min(rows.len().saturating_sub(v)).max(lo);
    sums[..lo - start].fill(0.0);
    sums[hi - start..].fill(0.0);
    for (o, ((a, b), c)) in sums[lo - start..hi - start].iter_mut().zip(
        rows[lo - v..hi - v]
            .iter()
            .zip(&rows[lo..hi])
            .zip(&rows[lo + v..hi + v]),
    ) {
        *o = a + b + c;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A grid of `rows` × `stride` cells with units in every cell off the two-cell margin
    /// except at random, the whole grid one band.
    fn unit_cells(rng: &mut impl Rng, stride: usize, rows: usize) -> Vec<usize> {
        (2 * stride..(rows - 2) * stride)
            .filter(|c| (2..stride - 2).contains(&(c % stride)) && rng.gen_bool(0.7))
            .collect()
    }

    fn grid(stride: usize, rows: usize) -> UnitGrid {
        UnitGrid {
            stride,
            cells: stride * rows,
            cell: Vec::new(),
        }
    }

    /// The separable sums are the 3 × 3 sums added one cell at a time, for every channel of
    /// every cell off the grid's outermost ring.
    #[test]
    fn sums_are_every_cells_neighbourhood_sums() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (n, stride, rows) in [(1, 7, 6), (2, 9, 5), (3, 12, 11)] {
            let cells = unit_cells(&mut rng, stride, rows);
            let values: Vec<f32> = (0..cells.len() * n)
                .map(|_| rng.gen_range(-1.0..1.0))
                .collect();
            let geom = grid(stride, rows);
            let at = UnitCells {
                bands: Bands::one(cells.len(), &geom),
                grid: &geom,
                cell: |k: usize| cells[k],
            };
            let mut sc = SumScratch::default();
            neighbourhood_sums(
                &mut Helper::serial(),
                &at,
                n,
                &|k, out| out.copy_from_slice(&values[k * n..(k + 1) * n]),
                &mut sc,
            );
            let mut grid = vec![0f32; stride * rows * n];
            for (k, &c) in cells.iter().enumerate() {
                grid[c * n..(c + 1) * n].copy_from_slice(&values[k * n..(k + 1) * n]);
            }
            for (k, &c) in cells.iter().enumerate() {
                for ch in 0..n {
                    let mut want = 0f32;
                    for dr in [-1i64, 0, 1] {
                        for dc in [-1i64, 0, 1] {
                            let o = (c as i64 + dr * stride as i64 + dc) as usize;
                            want += grid[o * n + ch];
                        }
                    }
                    let got = sc.sums[c * n + ch];
                    assert!(
                        (got - want).abs() < 1e-5,
                        "{n} channels, unit {k} at cell {c}: {got} against {want}"
                    );
                }
            }
        }
    }

    /// Two bands on two threads, either band first in the grid, give the units' sums and the
    /// map of one band on one thread, bit for bit.
    #[test]
    fn two_threads_sum_what_one_thread_does_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (stride, rows, n) = (13, 16, 3);
        let geom = grid(stride, rows);
        let cells = unit_cells(&mut rng, stride, rows);
        let values: Vec<f32> = (0..cells.len() * n)
            .map(|_| rng.gen_range(-1.0..1.0))
            .collect();
        let split_cell = 8 * stride;
        let k = cells.partition_point(|&c| c < split_cell);
        let one = Bands::one(cells.len(), &geom);
        let run = |bands: &Bands, order: &[usize], helper: &mut Helper| {
            let at = UnitCells {
                bands: bands.clone(),
                grid: &geom,
                cell: |k: usize| cells[order[k]],
            };
            let mut sc = SumScratch::default();
            neighbourhood_sums(
                helper,
                &at,
                n,
                &|k, out| out.copy_from_slice(&values[order[k] * n..(order[k] + 1) * n]),
                &mut sc,
            );
            let mut mapped = Vec::new();
            map_bands(helper, bands, &mut mapped, 0.0, &|units, out| {
                for (o, k) in out.iter_mut().zip(units) {
                    *o = sc.sums[cells[order[k]] * n];
                }
            });
            // Every unit's sums, in the natural order.
            let sums: Vec<[f32; 3]> = cells
                .iter()
                .map(|&c| [sc.sums[c * n], sc.sums[c * n + 1], sc.sums[c * n + 2]])
                .collect();
            (sums, mapped)
        };
        let natural: Vec<usize> = (0..cells.len()).collect();
        let (want_sums, want_map) = run(&one, &natural, &mut Helper::serial());
        // The first half's units in the upper band, then (a mirrored readout) in the lower.
        let upper_first = Bands(
            Band {
                units: 0..k,
                cells: 0..split_cell,
            },
            Some(Band {
                units: k..cells.len(),
                cells: split_cell..stride * rows,
            }),
        );
        let mut helper = Helper::new();
        let (sums, map) = run(&upper_first, &natural, &mut helper);
        assert_eq!(sums, want_sums);
        assert_eq!(map, want_map);
        let lower_first_order: Vec<usize> = (k..cells.len()).chain(0..k).collect();
        let m = cells.len() - k;
        let lower_first = Bands(
            Band {
                units: 0..m,
                cells: split_cell..stride * rows,
            },
            Some(Band {
                units: m..cells.len(),
                cells: 0..split_cell,
            }),
        );
        let (sums, map) = run(&lower_first, &lower_first_order, &mut helper);
        assert_eq!(sums, want_sums);
        let want_reordered: Vec<f32> = lower_first_order.iter().map(|&k| want_map[k]).collect();
        assert_eq!(map, want_reordered);
    }
}
