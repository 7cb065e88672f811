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

use super::neighbourhood::{map_units, neighbourhood_sums, unit_cells, Bands, SumScratch};
use super::{Measurement, UnitGeometry};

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
    }
}

/// A unit's verdict: it stays.
const KEEP: u8 = 0;
/// A unit's verdict: cloud.
const CLOUD: u8 = 1;
/// A unit's verdict: an obstruction.
const OBSTRUCTED: u8 = 2;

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
    let sums = &sc.sums.sums;
    map_units(&mut helper, bands, &mut sc.verdict, KEEP, &|k| {
        if f64::from(m.used_s0[k]) < dim {
            return OBSTRUCTED;
        }
        let c = 3 * cell(k);
        let [sx, sy, count] = [sums[c], sums[c + 1], sums[c + 2]];
        let incoherent = count >= 5.0 && sx * sx + sy * sy < coh2 * count * count;
        if incoherent && cfg.coherence_min > 0.0 {
            CLOUD
        } else {
            KEEP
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

/// Takes the units whose 3 × 3 neighbourhood is polarized less than `cfg.cloud_dop_fraction`
/// of what the fitted model expects, by more than three times the noise of its mean, out of
/// `m`: `shape(x, y)` is the model's unscaled DOP |w| at the fit coordinate
/// (x, y); the sky's scale is the 80th percentile of the ratio of measured DOP to |w| over the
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
    shape: impl Fn(f64, f64) -> f64 + Sync,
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
    // The model's |w| at every unit.
    map_units(&mut helper, bands, &mut sc.sample, 0.0, &|k| {
        shape(f64::from(m.fit.x[k]), f64::from(m.fit.y[k]))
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
    let mut r = std::mem::take(&mut sc.ratio);
    r.clear();
    r.extend((0..n).step_by((n / RATIO_SAMPLES).max(1)).filter_map(|k| {
        let (sum, ivar) = sums(k);
        (shapes[k] > 0.3 && tested(k, ivar)).then(|| sum / ivar)
    }));
    let raw = if r.is_empty() {
        0.0
    } else {
        let k = r.len() * 4 / 5;
        let (_, p80, _) = r.select_nth_unstable_by(k, f64::total_cmp);
        *p80
    };
    sc.ratio = r;
    // A sky polarized less than half as much as any clear sky is cloud all over.
    let overcast = raw < 0.5 * CLEAR_SKY_MIN_DOP;
    let limit = cfg.cloud_dop_fraction * raw.max(CLEAR_SKY_MIN_DOP);
    map_units(&mut helper, bands, &mut sc.verdict, KEEP, &|k| {
        // The mean below the limit by more than its noise: Σ(r/σ²) + m·√Σ(1/σ²) below the
        // limit times Σ(1/σ²).
        let (sum, ivar) = sums(k);
        let below = tested(k, ivar) && sum + DOP_NOISE_MARGIN * ivar.sqrt() < limit * ivar;
        if overcast || below {
            CLOUD
        } else {
            KEEP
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
