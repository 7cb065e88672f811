//! The sky mask: takes the units that do not show the clear sky out of a measurement before the
//! fit, on top of the fit's robust loss.
//!
//! * **Cloud.** The clear sky's AOP changes smoothly: a unit whose AOP disagrees with its
//!   neighbours' (the doubled E-vectors of the 3 × 3 units around it add up to a short mean
//!   vector) sees thick cloud, whose weak polarization leaves an AOP of noise and of the cloud's
//!   own, or the ragged edge of one. Units that are too weakly polarized for any AOP were
//!   already rejected by the DOP floor.
//! * **Obstruction.** A building, a tree or the vehicle seen against the sky is far dimmer
//!   than the open sky around it: a unit below a fraction of the frame's open-sky brightness
//!   (the 99th percentile of its units' intensity) is not sky.
//!
//! * **Too weakly polarized for the clear sky.** Once a fit has placed the sun, the model says
//!   how strongly each unit's sky should be polarized; thick cloud is polarized far less
//!   ([`apply_polarization_mask`]). Thin cloud, which lowers the DOP a little and keeps the
//!   AOP, stays in the fit.
//!
//! The masked units also leave the brightness samples of the half-turn choice: a bright cloud
//! or a dark wall on one side of the sky would otherwise decide it.

use super::neighbourhood::{map_bands, neighbourhood_sums, unit_cells, Bands, SumScratch};
use super::vector;
use super::{Measurement, UnitGeometry};

/// The fitted model's unscaled degree of polarization |w| at a fit coordinate (x, y), which
/// the DOP test compares the measured DOP with. Any `Fn(f64, f64) -> f64` is one; a model's own
/// implementation (the Berry family's field, `sky::BerryField`) inlines into the test's
/// vectorized loop, where a closure is called unit by unit.
pub trait ModelShape: Sync {
    /// |w| at (x, y).
    fn shape(&self, x: f64, y: f64) -> f64;
}

impl<F: Fn(f64, f64) -> f64 + Sync> ModelShape for F {
    #[inline(always)]
    fn shape(&self, x: f64, y: f64) -> f64 {
        self(x, y)
    }
}

/// Thresholds of the sky mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkyMask {
    /// Smallest length of the mean doubled E-vector of a unit's 3 × 3 neighbourhood (1: all
    /// agree; about 0.3 for random angles); below it the unit is cloud. 0 disables the test.
    pub coherence_min: f64,
    /// Largest intensity of an obstruction, as a fraction of the open sky's (the 99th
    /// percentile of the frame's unit intensities). 0 disables the test.
    pub dim_fraction: f64,
    /// Smallest DOP of a clear-sky unit as a fraction of what the fitted model expects there
    /// (the model's shape times the sky's DOP scale, at least [`CLEAR_SKY_MIN_DOP`]); below
    /// it the unit is cloud. 0 disables the test.
    pub cloud_dop_fraction: f64,
}

/// Smallest largest-DOP of a clear sky: even a hazy clear sky polarizes this much 90° from
/// the sun, while thick cloud stays below about 0.05.
pub const CLEAR_SKY_MIN_DOP: f64 = 0.2;

impl Default for SkyMask {
    fn default() -> Self {
        Self {
            coherence_min: 0.5,
            dim_fraction: 0.06,
            cloud_dop_fraction: 0.75,
        }
    }
}

/// Buffers of the sky mask, allocated on the first frame and reused.
#[derive(Debug, Clone, Default)]
pub(super) struct Scratch {
    /// The 3 × 3 neighbourhood sums.
    sums: SumScratch,
    /// Every fit unit's verdict ([`KEEP`], [`CLOUD`], [`OBSTRUCTED`]).
    verdict: Vec<u8>,
    /// Which fit units stay.
    keep: Vec<bool>,
    /// Which brightness samples stay.
    keep_bright: Vec<bool>,
    /// A sample of intensities for the percentile; the model's |w| at every fit unit.
    sample: Vec<f64>,
    /// Every brightness sample's index after the masked ones left.
    new_index: Vec<u32>,
    /// Ratios of measured to modelled DOP.
    ratio: Vec<f64>,
    /// The DOP fixed pattern's samples.
    fixed_sample: Vec<f64>,
}

impl Scratch {
    /// Makes room in the per-unit buffers for every unit of a geometry of `units`, so that a
    /// frame with a few more usable units than the last one allocates nothing.
    fn reserve_units(&mut self, units: usize) {
        self.verdict.clear();
        self.verdict.reserve(units);
        self.keep.clear();
        self.keep.reserve(units);
        self.sample.clear();
        self.sample.reserve(units);
        self.keep_bright.clear();
        self.keep_bright.reserve(units);
        // The DOP scale's and the fixed pattern's samples: at most 2·RATIO_SAMPLES (every
        // n/RATIO_SAMPLES-th unit, rounded down).
        for v in [&mut self.ratio, &mut self.fixed_sample] {
            v.clear();
            v.reserve(2 * RATIO_SAMPLES + 1);
        }
    }
}

/// A unit's verdict: it stays.
const KEEP: u8 = 0;
/// A unit's verdict: cloud.
const CLOUD: u8 = 1;
/// A unit's verdict: an obstruction.
const OBSTRUCTED: u8 = 2;

/// One unit's verdict of the first stage: [`OBSTRUCTED`] when its intensity `s0` is below
/// `dim`, else [`CLOUD`] when `coherence` is on and its neighbourhood's doubled E-vectors
/// (their sums `sx`, `sy` over `count` units, at least 5) add up to a mean shorter than
/// √`coh2`, else [`KEEP`]. Without a branch.
#[inline(always)]
pub(super) fn coherence_verdict(
    s0: f32,
    [sx, sy, count]: [f32; 3],
    dim: f64,
    coh2: f32,
    coherence: bool,
) -> u8 {
    let incoherent = (count >= 5.0) & (sx * sx + sy * sy < coh2 * count * count) & coherence;
    let obstructed = f64::from(s0) < dim;
    let cloud = if incoherent { CLOUD } else { KEEP };
    if obstructed {
        OBSTRUCTED
    } else {
        cloud
    }
}

/// Sets `sc.keep` from `sc.verdict` and returns how many units are cloud and how many
/// obstructed.
fn keep_from_verdicts(sc: &mut Scratch) -> (usize, usize) {
    sc.keep.clear();
    sc.keep.extend(sc.verdict.iter().map(|&v| v == KEEP));
    let count = |x| sc.verdict.iter().filter(|&&v| v == x).count();
    (count(CLOUD), count(OBSTRUCTED))
}

/// How many of its σ the mean DOP ratio of a unit's neighbourhood must fall below the clear
/// sky's limit for the unit to count as cloud (one-sided: about 1 clear unit in 740 by noise
/// alone).
const DOP_NOISE_MARGIN: f64 = 3.0;

/// One unit's part in [`dop_fixed_pattern`]: its ratio of measured DOP to the model's shape and
/// that ratio's inverse variance from the noise, the shape |w|, and its neighbourhood's sums
/// Σ(r/σ²) and Σ(1/σ²) (the unit's own included).
#[derive(Debug, Clone, Copy)]
struct FixedPatternSample {
    ratio: f64,
    ivar: f64,
    shape: f64,
    sum: f64,
    sum_ivar: f64,
}

/// The median of χ² with one degree of freedom.
const MEDIAN_CHI2_1: f64 = 0.454_936_423_119_572_7;

/// The variance of a unit's DOP beyond its noise in this frame, F (DOP², the same over the
/// sky): an uncalibrated sensor's gains and offsets (±10 % and ±0.1 of full scale within the
/// paper's bounds) move a unit's measured DOP by several hundredths, unit by unit, where the
/// sky's DOP does not change. From about [`RATIO_SAMPLES`] of the `n` fit units (`sample(k)`:
/// None for a unit the DOP test does not judge): a unit's ratio r less the mean r̄′ of its
/// neighbours without it has the variance σ² + σ̄′² + (F/|w|²)·(1 + 1/n′) (σ̄′² = 1/Σ′(1/σ²),
/// n′ ≈ Σ′(1/σ²)/(1/σ²) neighbours of like weight); each unit's F solved from its (r − r̄′)²
/// as if that were its median, and the median of those, at least 0. The median, not the
/// mean: the clouds' edges, where the sky itself changes from one unit to the next, are a
/// small part of the units. `scratch` is reused.
fn dop_fixed_pattern(
    n: usize,
    sample: &impl Fn(usize) -> Option<FixedPatternSample>,
    scratch: &mut Vec<f64>,
) -> f64 {
    scratch.clear();
    scratch.extend((0..n).step_by((n / RATIO_SAMPLES).max(1)).filter_map(|k| {
        let u = sample(k)?;
        let rest = u.sum_ivar - u.ivar;
        // Neighbours that weigh at least a tenth of the unit itself.
        if !(u.ivar > 0.0 && rest > 0.1 * u.ivar) {
            return None;
        }
        let others = (u.sum - u.ivar * u.ratio) / rest;
        let d = u.ratio - others;
        let noise = 1.0 / u.ivar + 1.0 / rest;
        let f = u.shape * u.shape * (d * d / MEDIAN_CHI2_1 - noise) / (1.0 + u.ivar / rest);
        f.is_finite().then_some(f)
    }));
    if scratch.is_empty() {
        return 0.0;
    }
    let k = scratch.len() / 2;
    scratch.select_nth_unstable_by(k, f64::total_cmp).1.max(0.0)
}

/// Every how many brightness samples the open-sky percentile reads.
const PERCENTILE_SAMPLES: usize = 4096;

/// About how many units the sky's DOP scale is read from.
const RATIO_SAMPLES: usize = 16384;

/// Applies the sky mask to `m`, measured over `geom` (before levelling): the masked units leave
/// the fit and the brightness samples and are counted in `m.rejected.cloud` and
/// `m.rejected.obstructed`; `m.low_dop_dim` counts the weakly polarized rejects that are as dim
/// as an obstruction.
pub fn apply_sky_mask(m: &mut Measurement, geom: &UnitGeometry, cfg: &SkyMask) {
    let n = m.fit.len();
    if n == 0 || m.used_unit.len() != n || (cfg.coherence_min <= 0.0 && cfg.dim_fraction <= 0.0) {
        return;
    }
    let mut sc = std::mem::take(&mut m.mask_scratch);
    sc.reserve_units(geom.len());
    // The open sky's brightness: the 99th percentile of the brightness samples.
    let stride = (m.bright_s0.len() / PERCENTILE_SAMPLES).max(1);
    sc.sample.clear();
    sc.sample
        .extend(m.bright_s0.iter().step_by(stride).copied());
    let dim = if sc.sample.is_empty() || cfg.dim_fraction <= 0.0 {
        f64::NEG_INFINITY
    } else {
        let k = (sc.sample.len() * 99 / 100).min(sc.sample.len() - 1);
        let (_, p90, _) = sc.sample.select_nth_unstable_by(k, f64::total_cmp);
        cfg.dim_fraction * *p90
    };

    // The fit units' doubled E-vectors on the grid, with a 1 where there is a unit, summed
    // over every 3 × 3 neighbourhood; then every unit's verdict. Both in the measurement's two
    // halves on two threads where it has them.
    let at = unit_cells(&m.used_unit, Bands::of(m, geom), geom);
    let (bands, cell) = (&at.bands, &at.cell);
    let mut helper = std::mem::take(&mut m.helper);
    neighbourhood_sums(
        &mut helper,
        &at,
        3,
        &|k, out| out.copy_from_slice(&[m.fit.mre[k], m.fit.mim[k], 1.0]),
        &mut sc.sums,
    );
    let coh2 = (cfg.coherence_min * cfg.coherence_min) as f32;
    let coherence = cfg.coherence_min > 0.0;
    let (sums, s0) = (&sc.sums.sums, &m.used_s0);
    map_bands(&mut helper, bands, &mut sc.verdict, KEEP, &|units, out| {
        // A chunk's neighbourhood sums gathered from the grid, then its verdicts in a loop
        // without a branch, which the compiler vectorizes.
        let mut gathered = [[0f32; 3]; CHUNK];
        for (start, out) in units.clone().step_by(CHUNK).zip(out.chunks_mut(CHUNK)) {
            let len = out.len();
            for (g, k) in gathered.iter_mut().zip(start..start + len) {
                let c = 3 * cell(k);
                *g = [sums[c], sums[c + 1], sums[c + 2]];
            }
            vector::coherence_verdicts(
                &vector::CoherenceChunk {
                    sums: &gathered[..len],
                    s0: &s0[start..start + len],
                    dim,
                    coh2,
                    coherence,
                },
                out,
            );
        }
    });
    m.helper = helper;
    drop(at);
    let (cloud, obstructed) = keep_from_verdicts(&mut sc);

    // The brightness samples of the dim and the masked units leave too.
    sc.keep_bright.clear();
    sc.keep_bright.extend(m.bright_s0.iter().map(|&s| s >= dim));
    let dim_samples = sc.keep_bright.iter().filter(|&&k| !k).count();
    m.low_dop_dim = dim_samples
        .saturating_sub(obstructed)
        .min(m.rejected.low_dop);
    m.rejected.cloud += cloud;
    m.rejected.obstructed += obstructed;
    drop_units(m, &mut sc);
    m.mask_scratch = sc;
}

/// Takes the fit units whose `sc.keep` flag is clear out of `m`, and with them the brightness
/// samples whose `sc.keep_bright` flag is clear and those of the dropped units.
fn drop_units(m: &mut Measurement, sc: &mut Scratch) {
    for (&keep, &b) in sc.keep.iter().zip(&m.used_bright) {
        sc.keep_bright[b as usize] &= keep;
    }
    if sc.keep.iter().any(|&k| !k) {
        m.retain_units(&sc.keep);
    }
    if sc.keep_bright.iter().any(|&k| !k) {
        m.retain_bright(&sc.keep_bright, &mut sc.new_index);
    }
}

/// Units whose verdicts are worked out together: their neighbourhood sums are gathered from the
/// grid into a buffer on the stack first.
const CHUNK: usize = 256;

/// Whether a unit's neighbourhood is polarized below the clear sky's `limit` by more than
/// [`DOP_NOISE_MARGIN`] times its noise, temporal and fixed-pattern (`fixed`, F): `sum` and
/// `ivar` are the neighbourhood's Σ(r/σ²) and Σ(1/σ²), `w` the model's |w| at the unit, `dop`
/// and `weight` the unit's own measured DOP and fit weight. The mean's variance is
/// 1/Σ(1/σ²) from the noise, and from the fixed pattern about F/(|w|²·n) over n neighbours of
/// like weight, n ≈ Σ(1/σ²) over the unit's own 1/σ². Units next to the sun and the neutral
/// points (|w| < 0.15) and units without neighbours are not tested. Without a branch: every
/// term is worked out and the tests combined at the end.
#[inline(always)]
pub(super) fn below_clear_sky(
    sum: f64,
    ivar: f64,
    w: f64,
    dop: f64,
    weight: f64,
    fixed: f64,
    limit: f64,
) -> bool {
    let tested = (w >= 0.15) & (ivar > 0.0);
    let own = if dop > 0.0 {
        0.25 * weight * w * w / (dop * dop)
    } else {
        0.0
    };
    // own/Σ(1/σ²) is 1/n for n neighbours of like weight; whatever the weights, the mean's
    // share of F lies between 1/9 (Σ(1/σ²)² ≥ (Σ 1/σ²)²/9) and 1.
    let share = (own / ivar).clamp(1.0 / 9.0, 1.0);
    let var = 1.0 / ivar + fixed * share / (w * w);
    tested & (sum / ivar + DOP_NOISE_MARGIN * var.sqrt() < limit)
}

/// Takes the units whose 3 × 3 neighbourhood is polarized less than `cfg.cloud_dop_fraction`
/// of what the fitted model expects, by more than three times the noise of its mean (the
/// sensor's noise model and the frame's fixed pattern of DOP, [`dop_fixed_pattern`]), out of
/// `m`: `shape` gives the model's unscaled DOP |w| at a fit coordinate ([`ModelShape`]); the
/// sky's scale is the 80th percentile of the ratio of measured DOP to |w| over the
/// well-polarized units (the clear part of the sky), at least [`CLEAR_SKY_MIN_DOP`]. Units
/// where |w| < 0.15 (next to the sun and the neutral points) are left alone, unless the scale
/// itself is below half of [`CLEAR_SKY_MIN_DOP`]: then the whole sky is cloud. Returns how many units were taken out (counted in
/// `m.rejected.cloud`; nothing when they are fewer than a twentieth of the fit), together with
/// their neighbours (the clouds' ragged edges; `geom` is
/// the unit geometry the measurement was made over). Nothing happens when the measurement's records do not match its fit
/// (units were levelled away).
pub fn apply_polarization_mask(
    m: &mut Measurement,
    geom: &UnitGeometry,
    shape: &impl ModelShape,
    cfg: &SkyMask,
) -> usize {
    let n = m.fit.len();
    if n == 0 || m.used_dop.len() != n || m.used_bright.len() != n || cfg.cloud_dop_fraction <= 0.0
    {
        return 0;
    }
    let cell_of = &geom.grid.cell;
    if geom.grid.cells == 0 || cell_of.len() != geom.len() {
        return 0;
    }
    let mut sc = std::mem::take(&mut m.mask_scratch);
    sc.reserve_units(geom.len());
    let at = unit_cells(&m.used_unit, Bands::of(m, geom), geom);
    let (bands, cell) = (&at.bands, &at.cell);
    let mut helper = std::mem::take(&mut m.helper);
    // The model's |w| at every unit, in a loop the compiler vectorizes.
    let (xs, ys) = (&m.fit.x, &m.fit.y);
    map_bands(&mut helper, bands, &mut sc.sample, 0.0, &|units, out| {
        vector::shapes(shape, &xs[units.clone()], &ys[units], out)
    });
    // Every unit's ratio of measured DOP to the model's shape, on the grid with its inverse
    // variance: the measured DOP's σ is about 2·DOP·σψ (the polarization's noise across it
    // equals its noise along it) and the fit's weight is 1/σψ², so the ratio r = DOP/|w| has
    // 1/σ² = weight·|w|²/(4·DOP²), and r/σ² = weight·|w|/(4·DOP). Units next to the sun and
    // the neutral points (|w| < 0.15), where the model's DOP says little, stay off the grid.
    // Cloud is a patch of sky, not a unit: every unit's ratio over the 3 × 3 units around it
    // is Σ(r/σ²)/Σ(1/σ²), and that mean's σ 1/√Σ(1/σ²). One unit's noise, or its own
    // polarizer error uncalibrated, does not make cloud.
    let shapes = &sc.sample;
    neighbourhood_sums(
        &mut helper,
        &at,
        2,
        &|k, out| {
            let w = shapes[k];
            let dop = f64::from(m.used_dop[k]);
            let weight = f64::from(m.fit.w[k]);
            if w >= 0.15 && weight > 0.0 && dop > 0.0 {
                let r = w / dop;
                let q = 0.25 * weight * r;
                out.copy_from_slice(&[q as f32, (q * r) as f32]);
            }
        },
        &mut sc.sums,
    );
    let grid_sums = &sc.sums.sums;
    let sums = |k: usize| {
        let c = 2 * cell(k);
        (f64::from(grid_sums[c]), f64::from(grid_sums[c + 1]))
    };
    // Whether a unit is tested: the model's DOP says something there and it has neighbours.
    let tested = |k: usize, ivar: f64| shapes[k] >= 0.15 && ivar > 0.0;
    // The sky's DOP scale from the clear part of the sky, also when cloud covers most of it:
    // the 80th percentile of the well-polarized units' neighbourhood means (read at most
    // every few units: a percentile needs no more).
    // The two samples on two threads: the scale's at most every few units (a percentile needs
    // no more), the fixed pattern's likewise.
    let (mut r, mut f) = (
        std::mem::take(&mut sc.ratio),
        std::mem::take(&mut sc.fixed_sample),
    );
    let (raw, fixed) = helper.join(
        || {
            r.clear();
            r.extend((0..n).step_by((n / RATIO_SAMPLES).max(1)).filter_map(|k| {
                let (sum, ivar) = sums(k);
                (shapes[k] > 0.3 && tested(k, ivar)).then(|| sum / ivar)
            }));
            if r.is_empty() {
                0.0
            } else {
                let k = r.len() * 4 / 5;
                let (_, p80, _) = r.select_nth_unstable_by(k, f64::total_cmp);
                *p80
            }
        },
        // The frame's fixed pattern of DOP: an uncalibrated sensor's gains and offsets make
        // neighbouring units' DOP differ by far more than their noise.
        || {
            dop_fixed_pattern(
                n,
                &|k| {
                    let (w, dop, weight) =
                        (shapes[k], f64::from(m.used_dop[k]), f64::from(m.fit.w[k]));
                    let (sum, ivar) = sums(k);
                    (tested(k, ivar) && weight > 0.0 && dop > 0.0).then(|| FixedPatternSample {
                        ratio: dop / w,
                        ivar: 0.25 * weight * w * w / (dop * dop),
                        shape: w,
                        sum,
                        sum_ivar: ivar,
                    })
                },
                &mut f,
            )
        },
    );
    (sc.ratio, sc.fixed_sample) = (r, f);
    // A sky polarized less than half as much as any clear sky is cloud all over.
    let overcast = raw < 0.5 * CLEAR_SKY_MIN_DOP;
    let limit = cfg.cloud_dop_fraction * raw.max(CLEAR_SKY_MIN_DOP);
    let (dops, weights) = (&m.used_dop, &m.fit.w);
    map_bands(&mut helper, bands, &mut sc.verdict, KEEP, &|units, out| {
        // A chunk's neighbourhood sums gathered from the grid, then its verdicts in a loop
        // without a branch, which the compiler vectorizes.
        let (mut sum, mut ivar, mut below) = ([0f32; CHUNK], [0f32; CHUNK], [false; CHUNK]);
        for (start, out) in units.clone().step_by(CHUNK).zip(out.chunks_mut(CHUNK)) {
            let len = out.len();
            for (j, k) in (start..start + len).enumerate() {
                let c = 2 * cell(k);
                (sum[j], ivar[j]) = (grid_sums[c], grid_sums[c + 1]);
            }
            let (sum, ivar) = (&sum[..len], &ivar[..len]);
            let range = start..start + len;
            let below = &mut below[..len];
            vector::below_clear_sky(
                &vector::DopChunk {
                    sum,
                    ivar,
                    shape: &shapes[range.clone()],
                    dop: &dops[range.clone()],
                    weight: &weights[range],
                    fixed,
                    limit,
                },
                below,
            );
            for (o, &b) in out.iter_mut().zip(below.iter()) {
                *o = if overcast || b { CLOUD } else { KEEP };
            }
        }
    });
    let (mut cloud, _) = keep_from_verdicts(&mut sc);
    // A few units below the model's DOP are the model's own shortfall, not cloud: the test
    // acts when cloud takes a twentieth of the fit or more.
    if !overcast && cloud * 20 < n {
        m.helper = helper;
        m.mask_scratch = sc;
        return 0;
    }
    // The ragged edges of the clouds go with them: a unit next to a cloud unit sees some of
    // the cloud's light, with its own AOP.
    if cloud > 0 && !overcast {
        let verdict = &sc.verdict;
        neighbourhood_sums(
            &mut helper,
            &at,
            1,
            &|k, out| {
                if verdict[k] != KEEP {
                    out[0] = 1.0;
                }
            },
            &mut sc.sums,
        );
        let near = &sc.sums.sums;
        for k in 0..n {
            if sc.keep[k] && near[cell(k)] > 0.0 {
                sc.keep[k] = false;
                cloud += 1;
            }
        }
    }
    m.helper = helper;
    drop(at);
    if cloud > 0 {
        sc.keep_bright.clear();
        sc.keep_bright.resize(m.bright_s0.len(), true);
        m.rejected.cloud += cloud;
        drop_units(m, &mut sc);
    }
    m.mask_scratch = sc;
    cloud
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Units in a row, each with its 3 × 3 neighbourhood's sums from its own ratio and eight
    /// neighbours' (drawn alike): every ratio the sky's `truth` plus temporal noise of σ
    /// `temporal` (the weight says so) plus a fixed pattern of variance `fixed`/|w|², at a
    /// model shape |w| between 0.2 and 1. A share `edges` of the units sit on a cloud's edge,
    /// where half of the neighbours see a sky half as polarized.
    fn estimate(fixed: f64, temporal: f64, edges: f64, seed: u64) -> f64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let unit = Normal::new(0.0, 1.0).unwrap();
        let n = 20_000;
        let units: Vec<FixedPatternSample> = (0..n)
            .map(|k| {
                let shape = 0.2 + 0.8 * (k as f64 / n as f64);
                let ivar = 1.0 / (temporal * temporal);
                let edge = (k as f64 / n as f64 * 7919.0).fract() < edges;
                let mut draw = |truth: f64| {
                    truth
                        + temporal * unit.sample(&mut rng)
                        + fixed.sqrt() / shape * unit.sample(&mut rng)
                };
                let ratio = draw(0.6);
                let (mut sum, mut sum_ivar) = (ratio * ivar, ivar);
                for j in 0..8 {
                    let truth = if edge && j < 4 { 0.3 } else { 0.6 };
                    sum += draw(truth) * ivar;
                    sum_ivar += ivar;
                }
                FixedPatternSample {
                    ratio,
                    ivar,
                    shape,
                    sum,
                    sum_ivar,
                }
            })
            .collect();
        let take = |k: usize| Some(units[k]);
        dop_fixed_pattern(n, &take, &mut Vec::new())
    }

    /// The fixed pattern is read back within 15 % beside temporal noise of several times its
    /// size or a fraction of it, a sensor without one reads (nearly) none, and cloud edges
    /// under a tenth of the units move the reading little.
    #[test]
    fn the_dop_fixed_pattern_is_read_back_from_neighbouring_units() {
        for (fixed, temporal) in [
            (0.03f64.powi(2), 0.01),
            (0.03f64.powi(2), 0.06),
            (0.0, 0.02),
        ] {
            let f = estimate(fixed, temporal, 0.0, 1);
            eprintln!("fixed {fixed:.2e}, noise {temporal}: read {f:.2e}");
            if fixed > 0.0 {
                assert!(
                    (f / fixed - 1.0).abs() < 0.15,
                    "{f} for {fixed} (noise {temporal})"
                );
            } else {
                // A clean sensor: at most a few per cent of the temporal variance.
                assert!(
                    f < 0.05 * temporal * temporal,
                    "{f} without a fixed pattern"
                );
            }
        }
        let fixed = 0.03f64.powi(2);
        let f = estimate(fixed, 0.01, 0.08, 2);
        eprintln!("fixed {fixed:.2e} with cloud edges: read {f:.2e}");
        assert!(
            (f / fixed - 1.0).abs() < 0.3,
            "{f} for {fixed} with cloud edges"
        );
    }
}
