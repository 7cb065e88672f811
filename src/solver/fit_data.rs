//! The fit's input: the units' ζ, measured doubled angles and weights as f32 columns, and the
//! clusters of units whose score sums give the fit's cluster-robust covariance.

/// Most clusters of units a fit keeps score sums for (see [`FitData::mark_cluster`]).
pub const MAX_CLUSTERS: usize = 64;

/// Structure-of-arrays input of the fit: the units' ζ, measured doubled angles and weights,
/// and the clusters (contiguous runs of units that lie together on the sky) whose score sums
/// give the cluster-robust covariance of the fit.
///
/// The columns are f32, read into f64 by the kernels, which compute and sum in f64: single
/// precision holds ζ and the unit E-vector to about 6·10⁻⁸, a thousandth of the AOP noise of
/// a whole frame's fit, and halves the bytes the measurement writes and every pass reads.
#[derive(Debug, Clone)]
pub struct FitData {
    /// Re ζ.
    pub x: Vec<f32>,
    /// Im ζ.
    pub y: Vec<f32>,
    /// Re e^{2iψ_m}.
    pub mre: Vec<f32>,
    /// Im e^{2iψ_m}.
    pub mim: Vec<f32>,
    /// Weight of each unit: 1/σ², σ the standard deviation of its measured AOP in radians
    /// (1 for unit weights).
    pub w: Vec<f32>,
    /// Start index of every cluster after the first (ascending; the first starts at 0).
    pub cluster_starts: Vec<usize>,
    /// Huber threshold of the loss on the normalised residual √w·sin Δ (∞: least squares).
    pub huber: f64,
}

impl Default for FitData {
    fn default() -> Self {
        Self::with_capacity(0)
    }
}

/// The columns of [`FitData`] the kernels read: x, y, mre, mim, w.
pub(super) type Columns<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32], &'a [f32]);

impl FitData {
    /// The columns x, y, mre, mim and w, each cut to [`FitData::len`] units (so that the
    /// kernels index them without bounds checks past the first).
    #[inline(always)]
    pub(super) fn columns(&self) -> Columns<'_> {
        let n = self.len();
        (
            &self.x[..n],
            &self.y[..n],
            &self.mre[..n],
            &self.mim[..n],
            &self.w[..n],
        )
    }

    /// Empty buffers able to hold `n` units without reallocating.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            x: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            mre: Vec::with_capacity(n),
            mim: Vec::with_capacity(n),
            w: Vec::with_capacity(n),
            cluster_starts: Vec::with_capacity(MAX_CLUSTERS),
            huber: f64::INFINITY,
        }
    }

    /// Number of units.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when there are no units.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Removes all units, keeping the allocation (and the loss).
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.mre.clear();
        self.mim.clear();
        self.w.clear();
        self.cluster_starts.clear();
    }

    /// Starts a new cluster at the next unit pushed (ignored past [`MAX_CLUSTERS`] and for an
    /// empty cluster).
    pub fn mark_cluster(&mut self) {
        self.mark_cluster_at(self.len());
    }

    /// Starts a cluster at unit `n` (as [`FitData::mark_cluster`] with `n` units pushed).
    fn mark_cluster_at(&mut self, n: usize) {
        let last = self.cluster_starts.last().copied().unwrap_or(0);
        if n > last && self.cluster_starts.len() + 1 < MAX_CLUSTERS {
            self.cluster_starts.push(n);
        }
    }

    /// Appends `other`'s units, with a cluster starting at its first unit and its own
    /// clusters after it: the same data, clusters included, as pushing its units here one by
    /// one, marking the same clusters (the measurement's two halves join this way).
    pub fn append(&mut self, other: &FitData) {
        self.mark_clusters_of(other);
        self.x.extend_from_slice(&other.x);
        self.y.extend_from_slice(&other.y);
        self.mre.extend_from_slice(&other.mre);
        self.mim.extend_from_slice(&other.mim);
        self.w.extend_from_slice(&other.w);
    }

    /// The cluster starts [`FitData::append`] makes for `other`'s units, before the units
    /// themselves are appended (column by column, by the caller).
    pub fn mark_clusters_of(&mut self, other: &FitData) {
        let offset = self.len();
        self.mark_cluster_at(offset);
        for &s in &other.cluster_starts {
            self.mark_cluster_at(offset + s);
        }
    }

    /// Index ranges of the clusters.
    pub fn clusters(&self) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        let n = self.len();
        let starts = std::iter::once(0).chain(self.cluster_starts.iter().map(move |&s| s.min(n)));
        let ends = self
            .cluster_starts
            .iter()
            .map(move |&s| s.min(n))
            .chain(std::iter::once(n));
        starts.zip(ends).filter(|(a, b)| b > a).map(|(a, b)| a..b)
    }

    /// About `target` units spread evenly over the data (every ⌊n/target⌋-th), contiguous,
    /// with the same weights, loss and clusters.
    pub fn subsample(&self, target: usize) -> FitData {
        let stride = (self.len() / target.max(1)).max(1);
        let mut out = FitData::with_capacity(self.len() / stride + 1);
        out.huber = self.huber;
        let mut next = self.cluster_starts.iter().peekable();
        for i in (0..self.len()).step_by(stride) {
            while next.peek().is_some_and(|&&s| s <= i) {
                next.next();
                out.mark_cluster();
            }
            out.push_f32(self.x[i], self.y[i], self.mre[i], self.mim[i], self.w[i]);
        }
        out
    }

    /// Appends one unit of weight 1.
    #[inline]
    pub fn push(&mut self, x: f64, y: f64, mre: f64, mim: f64) {
        self.push_weighted(x, y, mre, mim, 1.0);
    }

    /// Appends one unit of weight `w`.
    #[inline]
    pub fn push_weighted(&mut self, x: f64, y: f64, mre: f64, mim: f64, w: f64) {
        self.push_f32(x as f32, y as f32, mre as f32, mim as f32, w as f32);
    }

    /// Appends one unit as stored.
    #[inline]
    fn push_f32(&mut self, x: f32, y: f32, mre: f32, mim: f32, w: f32) {
        self.x.push(x);
        self.y.push(y);
        self.mre.push(mre);
        self.mim.push(mim);
        self.w.push(w);
    }

    /// Keeps the units whose flag in `keep` (one per unit) is set, in order, and moves the
    /// cluster starts with them (a cluster left empty is dropped), as [`FitData::retain_map`]
    /// with the units unchanged does.
    pub(crate) fn retain_flagged(&mut self, keep: &[bool]) {
        debug_assert_eq!(self.len(), keep.len(), "one flag per unit");
        let n = self.len().min(keep.len());
        let mut kept = 0;
        let mut ci = 0;
        for (i, &k) in keep[..n].iter().enumerate() {
            while ci < self.cluster_starts.len() && self.cluster_starts[ci] == i {
                self.cluster_starts[ci] = kept;
                ci += 1;
            }
            kept += usize::from(k);
        }
        for s in &mut self.cluster_starts[ci..] {
            *s = kept;
        }
        self.cluster_starts.dedup();
        for column in [
            &mut self.x,
            &mut self.y,
            &mut self.mre,
            &mut self.mim,
            &mut self.w,
        ] {
            crate::measure::retain_flagged(column, &keep[..n]);
        }
    }

    /// Keeps the units for which `keep` returns a replacement (x, y, mre, mim), in order,
    /// dropping the rest and moving the cluster starts with them.
    pub fn retain_map(&mut self, mut keep: impl FnMut(f64, f64, f64, f64) -> Option<[f64; 4]>) {
        let n = self.len();
        let mut kept = 0;
        let mut ci = 0;
        for i in 0..n {
            while ci < self.cluster_starts.len() && self.cluster_starts[ci] == i {
                self.cluster_starts[ci] = kept;
                ci += 1;
            }
            let unit = [self.x[i], self.y[i], self.mre[i], self.mim[i]].map(f64::from);
            if let Some([x, y, mre, mim]) = keep(unit[0], unit[1], unit[2], unit[3]) {
                self.x[kept] = x as f32;
                self.y[kept] = y as f32;
                self.mre[kept] = mre as f32;
                self.mim[kept] = mim as f32;
                self.w[kept] = self.w[i];
                kept += 1;
            }
        }
        for s in &mut self.cluster_starts[ci..] {
            *s = kept;
        }
        self.x.truncate(kept);
        self.y.truncate(kept);
        self.mre.truncate(kept);
        self.mim.truncate(kept);
        self.w.truncate(kept);
        self.cluster_starts.dedup();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dropping flagged units keeps the rest in order with their clusters, exactly as
    /// `retain_map` does: clusters emptied (the first among them) vanish, the others move.
    #[test]
    fn retain_flagged_keeps_what_retain_map_keeps() {
        let mut d = FitData::with_capacity(1000);
        for i in 0..1000 {
            if i % 37 == 0 {
                d.mark_cluster();
            }
            let v = i as f64;
            d.push_weighted(v, -v, (v * 0.1).cos(), (v * 0.1).sin(), 1.0 + v);
        }
        // Whole clusters out (the first, 0..37, and 370..407), and a ragged pattern elsewhere.
        let flags: Vec<bool> = (0..1000)
            .map(|i| !(i < 37 || (370..407).contains(&i)) && (i * 7919) % 11 != 3)
            .collect();
        let mut by_map = d.clone();
        let mut k = 0;
        by_map.retain_map(|x, y, mre, mim| {
            k += 1;
            flags[k - 1].then_some([x, y, mre, mim])
        });
        d.retain_flagged(&flags);
        let kept = flags.iter().filter(|&&f| f).count();
        assert_eq!(d.len(), kept);
        assert_eq!(d.cluster_starts, by_map.cluster_starts);
        assert_eq!(d.clusters().count(), by_map.clusters().count());
        // 28 clusters less the first, emptied, and 370..407's, which its neighbour absorbs.
        assert_eq!(d.clusters().count(), 26, "{:?}", d.cluster_starts);
        for (a, b) in [
            (&d.x, &by_map.x),
            (&d.y, &by_map.y),
            (&d.mre, &by_map.mre),
            (&d.mim, &by_map.mim),
            (&d.w, &by_map.w),
        ] {
            assert_eq!(a, b);
        }
        assert_eq!(d.x[0], 37.0);
    }
}
