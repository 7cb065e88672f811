//! Plain loops over the measurement's columns, compiled for AVX2 where the CPU has it.
//!
//! The masks' per-unit arithmetic (a model's |w|, a unit's verdict) and the measurement's last
//! step (every unit's E-vector normalised, its weight and DOP) are straight-line code over
//! slices that the compiler vectorizes by itself: built for the baseline x86-64 target it has
//! two lanes at most, with AVX2 four. Each kernel here is an `#[inline(always)]` function
//! behind a dispatcher that calls a copy of it compiled with AVX2 after
//! `is_x86_feature_detected!`, and the baseline copy elsewhere. The lanes do exactly what one
//! unit at a time does (no fused multiply-adds, no reordered sums), so both copies give the
//! same bits (`the_avx2_copies_give_the_baseline_bits`). A closure called in such a loop is
//! not inlined into the AVX2 copy, and the call keeps the loop scalar; an `#[inline(always)]`
//! function or trait method is, which is why the kernels take their inputs as structs of
//! slices and the model's shape as a [`super::ModelShape`].
#![allow(unsafe_code)]

/// Whether the AVX2 copies may run.
#[inline(always)]
fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Defines the dispatcher `$name` over the `#[inline(always)]` kernel `$kernel` and the kernel's
/// AVX2 copy `$avx2`.
macro_rules! dispatch {
    (
        $(#[$doc:meta])*
        fn $name:ident, $avx2:ident => $kernel:ident($($arg:ident: $ty:ty),* $(,)?)
    ) => {
        $(#[$doc])*
        pub(super) fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if avx2() {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { $avx2($($arg),*) };
            }
            $kernel($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn $avx2($($arg: $ty),*) {
            $kernel($($arg),*)
        }
    };
}

dispatch! {
    /// `out[j]` = the model's |w| at (`xs[j]`, `ys[j]`), over the shortest of the three.
    fn shapes, shapes_avx2 => shapes_kernel(
        shape: &impl super::ModelShape,
        xs: &[f32],
        ys: &[f32],
        out: &mut [f64],
    )
}

#[inline(always)]
fn shapes_kernel(shape: &impl super::ModelShape, xs: &[f32], ys: &[f32], out: &mut [f64]) {
    for ((o, &x), &y) in out.iter_mut().zip(xs).zip(ys) {
        *o = shape.shape(f64::from(x), f64::from(y));
    }
}

/// What a chunk of units' DOP verdicts read: each unit's neighbourhood sums Σ(r/σ²) and
/// Σ(1/σ²), the model's |w|, its measured DOP and its fit weight (one of each per unit), and
/// what the frame's units share.
pub(super) struct DopChunk<'a> {
    /// Σ(r/σ²) of each unit's neighbourhood.
    pub sum: &'a [f32],
    /// Σ(1/σ²) of each unit's neighbourhood.
    pub ivar: &'a [f32],
    /// The model's |w| at each unit.
    pub shape: &'a [f64],
    /// Each unit's measured DOP.
    pub dop: &'a [f32],
    /// Each unit's fit weight.
    pub weight: &'a [f32],
    /// The frame's fixed pattern of DOP, F.
    pub fixed: f64,
    /// The clear sky's limit.
    pub limit: f64,
}

dispatch! {
    /// `out[j]` = whether unit j of `c` is polarized below the clear sky
    /// ([`super::sky_mask::below_clear_sky`]), for every j of `out` (at most the chunk's length).
    fn below_clear_sky, below_clear_sky_avx2 => below_clear_sky_kernel(
        c: &DopChunk<'_>,
        out: &mut [bool],
    )
}

#[inline(always)]
fn below_clear_sky_kernel(c: &DopChunk<'_>, out: &mut [bool]) {
    let n = out
        .len()
        .min(c.sum.len())
        .min(c.ivar.len())
        .min(c.shape.len())
        .min(c.dop.len())
        .min(c.weight.len());
    let (out, sum, ivar) = (&mut out[..n], &c.sum[..n], &c.ivar[..n]);
    let (shape, dop, weight) = (&c.shape[..n], &c.dop[..n], &c.weight[..n]);
    for j in 0..n {
        out[j] = super::sky_mask::below_clear_sky(
            f64::from(sum[j]),
            f64::from(ivar[j]),
            shape[j],
            f64::from(dop[j]),
            f64::from(weight[j]),
            c.fixed,
            c.limit,
        );
    }
}

/// What a chunk of units' first-stage verdicts read ([`super::sky_mask::coherence_verdict`]):
/// each unit's neighbourhood sums (Σ of the doubled E-vectors' x and y, and the count) and its
/// intensity, and what the frame's units share.
pub(super) struct CoherenceChunk<'a> {
    /// Each unit's neighbourhood sums.
    pub sums: &'a [[f32; 3]],
    /// Each unit's intensity s0.
    pub s0: &'a [f32],
    /// The obstructions' largest intensity.
    pub dim: f64,
    /// The squared smallest mean length of a clear sky's doubled E-vectors.
    pub coh2: f32,
    /// Whether the coherence test is on.
    pub coherence: bool,
}

dispatch! {
    /// `out[j]` = unit j's verdict of the first stage, for every j of `out` (at most the chunk's
    /// length).
    fn coherence_verdicts, coherence_verdicts_avx2 => coherence_verdicts_kernel(
        c: &CoherenceChunk<'_>,
        out: &mut [u8],
    )
}

#[inline(always)]
fn coherence_verdicts_kernel(c: &CoherenceChunk<'_>, out: &mut [u8]) {
    for ((o, &sums), &s0) in out.iter_mut().zip(c.sums).zip(c.s0) {
        *o = super::sky_mask::coherence_verdict(s0, sums, c.dim, c.coh2, c.coherence);
    }
}

/// The units a measurement pass leaves for [`normalise`], one of each per unit: the doubled
/// E-vector at the length P of the linear polarization (`mre`, `mim`) and the numerator of
/// var ψ (`w`), turned into a unit vector and 1/var ψ in place; the intensity `s0`; and the
/// degree of polarization P/s0 written to `dop`.
pub(super) struct Polarizations<'a> {
    /// The E-vector's first component, then the unit vector's.
    pub mre: &'a mut [f32],
    /// The E-vector's second component, then the unit vector's.
    pub mim: &'a mut [f32],
    /// The numerator of var ψ, then 1/var ψ.
    pub w: &'a mut [f32],
    /// The intensity s0.
    pub s0: &'a [f32],
    /// The degree of polarization, written.
    pub dop: &'a mut [f32],
}

dispatch! {
    /// Normalises every unit of `p` (over the shortest of its columns).
    fn normalise, normalise_avx2 => normalise_kernel(
        p: Polarizations<'_>,
    )
}

#[inline(always)]
fn normalise_kernel(p: Polarizations<'_>) {
    let n = p
        .mre
        .len()
        .min(p.mim.len())
        .min(p.w.len())
        .min(p.s0.len())
        .min(p.dop.len());
    let (mre, mim, w) = (&mut p.mre[..n], &mut p.mim[..n], &mut p.w[..n]);
    let (s0, dop) = (&p.s0[..n], &mut p.dop[..n]);
    for j in 0..n {
        let (r, i, spread) = (f64::from(mre[j]), f64::from(mim[j]), f64::from(w[j]));
        let p2 = r * r + i * i;
        // A polarization too small for single precision (the pass's test was in f64) is a
        // unit of no weight with a finite direction; selects, not a branch, keep the loop
        // vectorized.
        let ok = p2 > 0.0;
        let root = p2.sqrt();
        let inv = if ok { 1.0 / root } else { 0.0 };
        mre[j] = if ok { (r * inv) as f32 } else { 1.0 };
        mim[j] = (i * inv) as f32;
        // var ψ = spread / (4·P⁴) (the turn into the ζ-plane keeps P).
        w[j] = if ok && spread > 0.0 {
            (4.0 * p2 * p2 / spread) as f32
        } else {
            0.0
        };
        dop[j] = if ok {
            (root / f64::from(s0[j])) as f32
        } else {
            0.0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sky::{AtmosParams, BerryField, SunPos};
    use rand::{Rng, SeedableRng};

    /// Every dispatcher (the AVX2 copy where the CPU has it) gives the baseline copy's results
    /// bit for bit, over random inputs that include the selects' edge cases (zero DOP, zero
    /// weight, a unit without neighbours, a polarization of zero).
    #[test]
    fn the_avx2_copies_give_the_baseline_bits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 1000;
        let mut pick = |p_zero: f64, lo: f32, hi: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    if rng.gen_bool(p_zero) {
                        0.0
                    } else {
                        rng.gen_range(lo..hi)
                    }
                })
                .collect()
        };
        let (sum, ivar, dop, weight) = (
            pick(0.0, 0.0, 3000.0),
            pick(0.1, 0.0, 9000.0),
            pick(0.1, 0.0, 0.8),
            pick(0.1, 0.0, 1e4),
        );
        let shape: Vec<f64> = pick(0.05, 0.0, 1.0).iter().map(|&v| f64::from(v)).collect();
        let chunk = DopChunk {
            sum: &sum,
            ivar: &ivar,
            shape: &shape,
            dop: &dop,
            weight: &weight,
            fixed: 1e-5,
            limit: 0.3,
        };
        let (mut a, mut b) = (vec![false; n], vec![false; n]);
        below_clear_sky(&chunk, &mut a);
        below_clear_sky_kernel(&chunk, &mut b);
        assert_eq!(a, b);
        assert!(
            a.iter().any(|&v| v) && a.iter().any(|&v| !v),
            "both verdicts occur"
        );

        let sums: Vec<[f32; 3]> = (0..n)
            .map(|k| [sum[k] / 3000.0 - 0.5, dop[k] - 0.4, (k % 10) as f32])
            .collect();
        let coh = CoherenceChunk {
            sums: &sums,
            s0: &weight,
            dim: 300.0,
            coh2: 0.25,
            coherence: true,
        };
        let (mut a, mut b) = (vec![0u8; n], vec![0u8; n]);
        coherence_verdicts(&coh, &mut a);
        coherence_verdicts_kernel(&coh, &mut b);
        assert_eq!(a, b);

        let field = BerryField::new(
            &SunPos::new(0.7, 0.5),
            &AtmosParams {
                a: 0.2,
                k1: 1.1,
                k2: 0.9,
            },
        );
        let (xs, ys) = (pick(0.0, -1.0, 1.0), pick(0.0, -1.0, 1.0));
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        shapes(&field, &xs, &ys, &mut a);
        shapes_kernel(&field, &xs, &ys, &mut b);
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );

        let (mre, mim, w, s0) = (
            pick(0.05, -0.3, 0.3),
            pick(0.05, -0.3, 0.3),
            pick(0.05, 0.0, 1e-6),
            pick(0.0, 0.05, 1.0),
        );
        let run = |f: fn(Polarizations<'_>)| {
            let (mut mre, mut mim, mut w, mut dop) =
                (mre.clone(), mim.clone(), w.clone(), vec![0.0; n]);
            f(Polarizations {
                mre: &mut mre,
                mim: &mut mim,
                w: &mut w,
                s0: &s0,
                dop: &mut dop,
            });
            [mre, mim, w, dop].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
        };
        assert_eq!(run(normalise), run(normalise_kernel));
    }
}
