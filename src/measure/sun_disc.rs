//! The sun disc in a raw frame: the saturated core the disc and its glare leave on the
//! sensor, found inside search windows (where the sun can be), told apart from what else can
//! saturate (a bright cloud, a reflection, a lens-flare ghost) and located to a fraction of a
//! pixel despite blooming along the sensor's columns.
//!
//! Numerical core, no I/O. The method, per window:
//!
//! 1. saturated pixels (any raw pixel at the format's largest code) grouped into 4-connected
//!    components;
//! 2. per component, the *streak columns*: columns whose saturated run is longer than the
//!    component's widest row plus two pixels, which only charge overflowing along a column
//!    (blooming) makes;
//! 3. the component must fit inside the window (a larger saturated region is no disc), be
//!    round once the streaks are set aside (its tallest non-streak column within a factor 2
//!    of its widest row, and its area within a factor 1.5 of that circle's) and no wider than
//!    the largest disc with glare;
//! 4. a glare halo must surround it: the mean of a ring just outside the core must exceed the
//!    sky farther out by [`DiscLimits::min_glare`] of full scale. A reflection or a flare
//!    ghost has a hard edge and no halo;
//! 5. the centre is the centroid of the brightness above the sky in a square twice the core's
//!    size, pixels weighted by their overlap with the square (so that the square's pixel grid
//!    does not pull the centre to a pixel), iterated three times. The column coordinate uses
//!    every pixel (the streaks lie along the disc's own columns, symmetric about its centre);
//!    the row coordinate leaves the streak columns out (their overflow need not be symmetric
//!    up and down).
//!
//! The sun is the passing component with the strongest glare; two passing components of
//! similar glare far apart are refused (no safe choice).

use crate::pixel::RawFrame;

/// A square region of a frame where the sun can be, frame pixels (pixel centres at integer
/// coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscWindow {
    /// Column of the window's centre.
    pub u: f64,
    /// Row of the window's centre.
    pub v: f64,
    /// Half the window's side.
    pub half_size_px: f64,
}

/// What counts as a sun disc with its glare.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscLimits {
    /// Largest width of the saturated core (the disc and its glare), frame pixels.
    pub max_core_px: f64,
    /// Smallest width of the saturated core, frame pixels: the disc itself, a thousand times
    /// the sky, always saturates, so a smaller spot (a flare ghost's few clipped pixels, a
    /// glint) is not the sun.
    pub min_core_px: f64,
    /// Smallest excess of the glare ring's mean over the sky farther out, full scale.
    pub min_glare: f64,
}

impl Default for DiscLimits {
    fn default() -> Self {
        Self {
            max_core_px: 60.0,
            min_core_px: 1.0,
            min_glare: 0.04,
        }
    }
}

/// A sun disc found in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscFix {
    /// Column of the disc's centre, frame pixels.
    pub u: f64,
    /// Row of the disc's centre, frame pixels.
    pub v: f64,
    /// Width of the saturated core, pixels.
    pub core_px: f64,
    /// Excess of the glare ring over the sky farther out, full scale.
    pub glare: f64,
    /// Columns that bloom beyond the core.
    pub streak_columns: usize,
}

/// The outcome of a search.
#[derive(Debug, Clone, PartialEq)]
pub enum DiscSearch {
    /// The disc.
    Found(DiscFix),
    /// Nothing saturated in the windows.
    NotFound,
    /// Something saturated that is not a usable disc, and why.
    Rejected(DiscRejection),
}

/// Why something saturated is not a usable disc (figures in frame pixels and full scale).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DiscRejection {
    /// The saturated region touches the frame's edge.
    FrameEdge,
    /// Wider than a disc with glare, or reaching past the search window.
    TooWide {
        /// Its width (at least), pixels.
        width: u32,
        /// The largest allowed.
        max: f64,
    },
    /// Narrower than the sun's disc.
    TooSmall {
        /// Its width, pixels.
        width: u32,
        /// The disc's.
        min: f64,
    },
    /// Not round once the streaks are set aside.
    NotRound {
        /// Widest row, pixels.
        width: u32,
        /// Tallest non-streak column, pixels.
        height: u32,
        /// Its area over its circle's.
        fill: f64,
    },
    /// Saturated in some polarizer channels only: bright, polarized sky, not the disc, which
    /// saturates every channel of its units.
    Partial {
        /// Share of its pixels (the streaks left out) whose whole 2 × 2 unit is saturated.
        share: f64,
    },
    /// Lopsided: the centroid of its non-streak pixels lies off the middle of their extent,
    /// as where a bright cloud or a reflection touches the disc (the disc alone, even drawn
    /// out by the lens, is symmetric).
    Lopsided {
        /// The centroid's distance from the middle, pixels.
        offset_px: f64,
        /// The largest allowed.
        max_px: f64,
    },
    /// No sky around it to measure the glare against.
    NoSky,
    /// The glare around it is cut off by the lens's image circle.
    ImageCircle,
    /// No glare around it: a reflection or a flare ghost.
    NoGlare {
        /// Glare ring over the sky farther out.
        glare: f64,
        /// The least a disc has.
        min: f64,
    },
    /// Glare uneven around it: a bright cloud's saturated crest, not the disc, whose glare
    /// goes evenly all around it.
    UnevenGlare {
        /// The weakest sector's excess over the sky, full scale.
        weakest: f64,
        /// The strongest sector's.
        strongest: f64,
        /// The whole ring's.
        mean: f64,
    },
    /// Two sun-like discs of similar glare far apart.
    TwoDiscs {
        /// The first's centre.
        first: [f64; 2],
        /// The second's.
        second: [f64; 2],
    },
}

impl std::fmt::Display for DiscRejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            DiscRejection::FrameEdge => {
                write!(f, "the saturated region around the sun touches the frame's edge")
            }
            DiscRejection::TooWide { width, max } => write!(
                f,
                "the saturated region around the sun is wider than a disc with glare ({width} pixels or more, at most {max:.0})"
            ),
            DiscRejection::TooSmall { width, min } => write!(
                f,
                "a saturated spot narrower than the sun's disc ({width} pixels, the disc {min:.1}): a glint or a flare ghost"
            ),
            DiscRejection::NotRound { width, height, fill } => write!(
                f,
                "the saturated region is not round ({width}×{height} pixels, {:.0} % of its circle)",
                100.0 * fill
            ),
            DiscRejection::Partial { share } => write!(
                f,
                "only some polarizer channels saturate there ({:.0} % of the pixels in fully saturated units): bright polarized sky, not the disc",
                100.0 * share
            ),
            DiscRejection::Lopsided { offset_px, max_px } => write!(
                f,
                "the saturated region is lopsided (its centroid {offset_px:.1} pixels from its middle, at most {max_px:.1}): a bright cloud or a reflection against the disc"
            ),
            DiscRejection::NoSky => write!(f, "no sky around the saturated region"),
            DiscRejection::ImageCircle => write!(
                f,
                "the disc's glare is cut off by the edge of the lens's image circle"
            ),
            DiscRejection::NoGlare { glare, min } => write!(
                f,
                "a saturated spot without glare around it ({glare:.2} of full scale above the sky, at least {min:.2}): a reflection or a lens-flare ghost"
            ),
            DiscRejection::UnevenGlare {
                weakest,
                strongest,
                mean,
            } => write!(
                f,
                "the glare is not even around the saturated region ({weakest:.3} to {strongest:.3} of full scale above the sky by side, the mean {mean:.3}): a bright cloud, not the disc"
            ),
            DiscRejection::TwoDiscs { first, second } => write!(
                f,
                "two sun-like discs with glare, at ({:.1}, {:.1}) and ({:.1}, {:.1}) pixels",
                first[0], first[1], second[0], second[1]
            ),
        }
    }
}

/// Buffers of the search, reused from frame to frame.
#[derive(Debug, Clone, Default)]
pub struct DiscScratch {
    values: Vec<u16>,
    labels: Vec<u32>,
    stack: Vec<u32>,
    members: Vec<u32>,
    rows: Vec<u32>,
    cols: Vec<u32>,
    streak: Vec<bool>,
    passed: Vec<DiscFix>,
}

/// A window clipped to the frame.
#[derive(Debug, Clone, Copy)]
struct Box2 {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
}

/// One component's verdict.
enum Verdict {
    Pass(DiscFix),
    Fail(DiscRejection),
}

/// Looks for the sun disc inside `windows` of `frame`.
pub fn find_sun_disc(
    frame: &RawFrame<'_>,
    windows: &[DiscWindow],
    limits: &DiscLimits,
    scratch: &mut DiscScratch,
) -> DiscSearch {
    let mut passed = std::mem::take(&mut scratch.passed);
    passed.clear();
    let mut failed: Option<(u32, DiscRejection)> = None;
    for win in windows {
        let Some(bx) = clip(frame, win) else { continue };
        search_window(
            frame,
            bx,
            limits,
            scratch,
            &mut |n, verdict| match verdict {
                Verdict::Pass(f) => passed.push(f),
                Verdict::Fail(why) => {
                    if failed.as_ref().is_none_or(|(m, _)| n > *m) {
                        failed = Some((n, why));
                    }
                }
            },
        );
    }
    // Windows overlap: the same disc can be found twice.
    passed.dedup_by(|a, b| (a.u - b.u).hypot(a.v - b.v) < 1.0);
    passed.sort_by(|a, b| b.glare.total_cmp(&a.glare));
    let out = match passed.as_slice() {
        [] => failed.map_or(DiscSearch::NotFound, |(_, why)| DiscSearch::Rejected(why)),
        [best, rest @ ..] => {
            let rival = rest.iter().find(|o| {
                o.glare >= 0.7 * best.glare
                    && (o.u - best.u).hypot(o.v - best.v) > 2.0 * best.core_px.max(o.core_px)
            });
            match rival {
                Some(o) => DiscSearch::Rejected(DiscRejection::TwoDiscs {
                    first: [best.u, best.v],
                    second: [o.u, o.v],
                }),
                None => DiscSearch::Found(*best),
            }
        }
    };
    scratch.passed = passed;
    out
}

fn clip(frame: &RawFrame<'_>, win: &DiscWindow) -> Option<Box2> {
    let (fw, fh) = (f64::from(frame.width()), f64::from(frame.height()));
    let h = win.half_size_px.max(1.0);
    if !(win.u.is_finite() && win.v.is_finite() && h.is_finite()) {
        return None;
    }
    let x0 = (win.u - h).floor().clamp(0.0, fw);
    let x1 = (win.u + h).ceil().clamp(0.0, fw);
    let y0 = (win.v - h).floor().clamp(0.0, fh);
    let y1 = (win.v + h).ceil().clamp(0.0, fh);
    (x1 - x0 >= 3.0 && y1 - y0 >= 3.0).then_some(Box2 {
        x0: x0 as u32,
        y0: y0 as u32,
        w: (x1 - x0) as u32,
        h: (y1 - y0) as u32,
    })
}

fn search_window(
    frame: &RawFrame<'_>,
    bx: Box2,
    limits: &DiscLimits,
    s: &mut DiscScratch,
    report: &mut dyn FnMut(u32, Verdict),
) {
    let max = frame.format().max_value();
    let (w, h) = (bx.w as usize, bx.h as usize);
    s.values.clear();
    for y in 0..bx.h {
        for x in 0..bx.w {
            s.values.push(frame.pixel(bx.x0 + x, bx.y0 + y));
        }
    }
    s.labels.clear();
    s.labels.resize(w * h, 0);
    let mut next = 0u32;
    for start in 0..w * h {
        if s.values[start] < max || s.labels[start] != 0 {
            continue;
        }
        next += 1;
        s.members.clear();
        s.stack.clear();
        s.stack.push(start as u32);
        s.labels[start] = next;
        while let Some(i) = s.stack.pop() {
            s.members.push(i);
            let i = i as usize;
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if s.values[j] >= max && s.labels[j] == 0 {
                    s.labels[j] = next;
                    s.stack.push(j as u32);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        // A lone saturated pixel is a hot pixel or noise, not a disc.
        if s.members.len() < 2 {
            continue;
        }
        let n = s.members.len() as u32;
        let verdict = judge(frame, bx, limits, s);
        report(n, verdict);
    }
}

/// Tests one component (in `s.members`) and locates it.
fn judge(frame: &RawFrame<'_>, bx: Box2, limits: &DiscLimits, s: &mut DiscScratch) -> Verdict {
    let (w, h) = (bx.w as usize, bx.h as usize);
    s.rows.clear();
    s.rows.resize(h, 0);
    s.cols.clear();
    s.cols.resize(w, 0);
    for &i in &s.members {
        let i = i as usize;
        s.rows[i / w] += 1;
        s.cols[i % w] += 1;
    }
    let wmax = s.rows.iter().copied().max().unwrap_or(0);
    s.streak.clear();
    s.streak.extend(s.cols.iter().map(|&c| c > wmax + 2));
    let streaks = s.streak.iter().filter(|&&b| b).count();
    let abs = |i: u32| -> (u32, u32) {
        let i = i as usize;
        (bx.x0 + (i % w) as u32, bx.y0 + (i / w) as u32)
    };
    let at = |i: u32| -> (f64, f64) {
        let (x, y) = abs(i);
        (f64::from(x), f64::from(y))
    };
    let (fw, fh) = (frame.width(), frame.height());
    let mut clipped_window = false;
    let mut clipped_frame = false;
    for &i in &s.members {
        let (x, y) = ((i as usize) % w, (i as usize) / w);
        if s.streak[x] && (y == 0 || y + 1 == h) {
            // A streak may run out of the window; the core may not.
            continue;
        }
        if x == 0 || x + 1 == w || y == 0 || y + 1 == h {
            let (ax, ay) = abs(i);
            if ax == 0 || ay == 0 || ax + 1 == fw || ay + 1 == fh {
                clipped_frame = true;
            } else {
                clipped_window = true;
            }
        }
    }
    if clipped_frame {
        return Verdict::Fail(DiscRejection::FrameEdge);
    }
    if f64::from(wmax) < limits.min_core_px {
        return Verdict::Fail(DiscRejection::TooSmall {
            width: wmax,
            min: limits.min_core_px,
        });
    }
    if clipped_window || f64::from(wmax) > limits.max_core_px {
        return Verdict::Fail(DiscRejection::TooWide {
            width: wmax,
            max: limits.max_core_px,
        });
    }
    // Roundness with the streaks set aside.
    let hmax = s
        .cols
        .iter()
        .zip(&s.streak)
        .filter(|(_, &st)| !st)
        .map(|(&c, _)| c)
        .max()
        .unwrap_or(wmax);
    let area: u32 = s.cols.iter().map(|&c| c.min(wmax)).sum();
    let circle = std::f64::consts::PI * f64::from(wmax).powi(2) / 4.0;
    let ratio = f64::from(hmax) / f64::from(wmax.max(1));
    let fill = f64::from(area) / circle.max(1.0);
    if !(0.5..=2.0).contains(&ratio) || !(0.45..=1.6).contains(&fill) {
        return Verdict::Fail(DiscRejection::NotRound {
            width: wmax,
            height: hmax,
            fill,
        });
    }
    // Every channel saturated: the disc clips all four polarizers of its units, bright
    // polarized sky only the ones facing its E-vector.
    {
        let max = frame.format().max_value();
        // The streaks' pixels are charge overflowing along a column, not light: left out.
        let core = s.members.iter().filter(|&&i| !s.streak[(i as usize) % w]);
        let full = core
            .clone()
            .filter(|&&i| {
                let (ax, ay) = abs(i);
                let (ux, uy) = (ax & !1, ay & !1);
                ux + 1 < fw
                    && uy + 1 < fh
                    && [(0, 0), (1, 0), (0, 1), (1, 1)]
                        .iter()
                        .all(|&(dx, dy)| frame.pixel(ux + dx, uy + dy) >= max)
            })
            .count();
        // A small disc's edge pixels share their units with the sky: a fifth is the least a
        // core of three pixels across keeps (one whole unit of its nine pixels, and more).
        let share = full as f64 / core.count().max(1) as f64;
        if full == 0 || share < 0.2 {
            return Verdict::Fail(DiscRejection::Partial { share });
        }
    }
    // Symmetry: the non-streak pixels' centroid in the middle of their extent.
    {
        let (mut n, mut sx, mut sy) = (0usize, 0.0, 0.0);
        let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
        for &i in &s.members {
            let (x, y) = ((i as usize) % w, (i as usize) / w);
            if !s.streak[x] {
                n += 1;
                sx += x as f64;
                sy += y as f64;
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
        }
        if n > 0 {
            let du = sx / n as f64 - 0.5 * (x0 + x1) as f64;
            let dv = sy / n as f64 - 0.5 * (y0 + y1) as f64;
            let offset_px = du.hypot(dv);
            let max_px = (0.15 * f64::from(wmax)).max(1.5);
            if offset_px > max_px {
                return Verdict::Fail(DiscRejection::Lopsided { offset_px, max_px });
            }
        }
    }
    // A first centre: columns from every pixel, rows from the non-streak columns (every
    // pixel when all columns bloom).
    let (mut su, mut sv, mut nv) = (0.0, 0.0, 0usize);
    for &i in &s.members {
        su += at(i).0;
    }
    for &i in &s.members {
        if !s.streak[(i as usize) % w] {
            sv += at(i).1;
            nv += 1;
        }
    }
    if nv == 0 {
        for &i in &s.members {
            let y = (i as usize) / w;
            if s.rows[y] * 2 >= wmax {
                sv += at(i).1;
                nv += 1;
            }
        }
    }
    let mut cu = su / s.members.len() as f64;
    let mut cv = sv / nv.max(1) as f64;
    let (cu0, cv0) = (cu, cv);
    let r = 0.5 * f64::from(wmax) + 0.5;
    // Streak columns in frame coordinates.
    let streak_cols: (u32, u32) = {
        let first = s.streak.iter().position(|&b| b);
        let last = s.streak.iter().rposition(|&b| b);
        match (first, last) {
            (Some(a), Some(b)) => (bx.x0 + a as u32, bx.x0 + b as u32),
            _ => (1, 0),
        }
    };
    // The band of streak columns and one column either side (partly bloomed pixels).
    let in_streak = |x: i64| x + 1 >= i64::from(streak_cols.0) && x <= i64::from(streak_cols.1) + 1;
    let max = f64::from(frame.format().max_value());
    let ring = |cu: f64, cv: f64, lo: f64, hi: f64| -> Option<f64> {
        let (mut sum, mut n) = (0.0, 0usize);
        let (x0, x1) = ((cu - hi).floor() as i64, (cu + hi).ceil() as i64);
        let (y0, y1) = ((cv - hi).floor() as i64, (cv + hi).ceil() as i64);
        for y in y0..=y1 {
            for x in x0..=x1 {
                if x < 0 || y < 0 || x >= i64::from(fw) || y >= i64::from(fh) || in_streak(x) {
                    continue;
                }
                let d = (x as f64 - cu).hypot(y as f64 - cv);
                let p = f64::from(frame.pixel(x as u32, y as u32));
                // Pixels outside the lens's image circle are no sky.
                if d >= lo && d <= hi && p >= 0.02 * max {
                    sum += p;
                    n += 1;
                }
            }
        }
        (n > 0).then(|| sum / n as f64 / max)
    };
    let (Some(inner), Some(outer)) = (
        ring(cu, cv, r + 1.0, 2.0 * r + 2.0),
        ring(cu, cv, 3.0 * r + 3.0, 4.0 * r + 5.0),
    ) else {
        return Verdict::Fail(DiscRejection::NoSky);
    };
    // Where the lens's image circle ends the glare is cut off: no symmetric centroid there.
    let dark = (2.0 * r + 3.0).ceil() as i64;
    let (ru, rv) = (cu.round() as i64, cv.round() as i64);
    let mut cut = false;
    for y in (rv - dark).max(0)..=(rv + dark).min(i64::from(fh) - 1) {
        for x in (ru - dark).max(0)..=(ru + dark).min(i64::from(fw) - 1) {
            if f64::from(frame.pixel(x as u32, y as u32)) < 0.02 * max {
                cut = true;
            }
        }
    }
    if cut {
        return Verdict::Fail(DiscRejection::ImageCircle);
    }
    let glare = inner - outer;
    if glare < limits.min_glare {
        return Verdict::Fail(DiscRejection::NoGlare {
            glare,
            min: limits.min_glare,
        });
    }
    // The sky under the glare: a plane fitted to the outer ring.
    let plane = sky_plane(frame, cu, cv, 3.0 * r + 3.0, 4.0 * r + 5.0, &in_streak);
    let floor = |x: f64, y: f64| match plane {
        Some([a, b, c]) => a + b * (x - cu0) + c * (y - cv0),
        None => outer * max,
    };
    // The glare is an even halo all around the core, as the lens spreads the disc's light: in
    // every sector of the inner ring the excess over the sky is near the ring's mean. A bright
    // cloud's saturated crest sits on the cloud's own slopes: it falls back to the cloud, or
    // below it, on one side at least, or runs on along a ridge.
    if let Some([weakest, strongest, mean]) = uneven_halo(frame, (cu, cv), r, &in_streak, &floor) {
        return Verdict::Fail(DiscRejection::UnevenGlare {
            weakest,
            strongest,
            mean,
        });
    }
    let half = 2.0 * r + 2.0;
    for _ in 0..3 {
        let (mut wu, mut wv, mut swu, mut swv) = (0.0, 0.0, 0.0, 0.0);
        let (x0, x1) = ((cu - half).floor() as i64, (cu + half).ceil() as i64);
        let (y0, y1) = ((cv - half).floor() as i64, (cv + half).ceil() as i64);
        for y in y0..=y1 {
            let oy = overlap(y as f64, cv - half, cv + half);
            if oy <= 0.0 || y < 0 || y >= i64::from(fh) {
                continue;
            }
            for x in x0..=x1 {
                let ox = overlap(x as f64, cu - half, cu + half);
                if ox <= 0.0 || x < 0 || x >= i64::from(fw) {
                    continue;
                }
                let (xf, yf) = (x as f64, y as f64);
                let b =
                    (f64::from(frame.pixel(x as u32, y as u32)) - floor(xf, yf)).max(0.0) * ox * oy;
                wu += b;
                swu += b * x as f64;
                if !in_streak(x) {
                    wv += b;
                    swv += b * y as f64;
                }
            }
        }
        if wu <= 0.0 {
            break;
        }
        cu = swu / wu;
        if wv > 0.0 {
            cv = swv / wv;
        }
    }
    Verdict::Pass(DiscFix {
        u: cu,
        v: cv,
        core_px: f64::from(wmax),
        glare,
        streak_columns: streaks,
    })
}

/// Sectors of the inner ring that [`uneven_halo`] compares.
const HALO_SECTORS: usize = 8;

/// The least share of the inner ring's mean excess over the sky that every sector of it must
/// have, and the inverse of the most (a disc's glare with the independent renderer's lens at
/// full resolution: its sectors within 0.74–1.30 of the mean; a bright cloud's crest: a sector
/// below 0, or one at 2.6 times the mean along a ridge).
const HALO_MIN_SHARE: f64 = 0.5;

/// The weakest and the strongest sector's and the whole inner ring's mean excess over the sky
/// `floor` (codes), full scale, when a sector lies below [`HALO_MIN_SHARE`] of the mean or
/// above its inverse; None when the halo is even all around. The inner ring is the one of the
/// glare test, [r + 1, 2r + 2] from `c`, without the columns `skip` says (blooming) and the
/// pixels outside the image circle; a sector with fewer than four pixels left is not judged.
fn uneven_halo(
    frame: &RawFrame<'_>,
    (cu, cv): (f64, f64),
    r: f64,
    skip: &dyn Fn(i64) -> bool,
    floor: &dyn Fn(f64, f64) -> f64,
) -> Option<[f64; 3]> {
    let max = f64::from(frame.format().max_value());
    let (mut sum, mut count) = ([0.0f64; HALO_SECTORS], [0usize; HALO_SECTORS]);
    let ring = Annulus {
        cu,
        cv,
        lo: r + 1.0,
        hi: 2.0 * r + 2.0,
    };
    ring.visit(frame, skip, |dx, dy, p| {
        let turn = (dy.atan2(dx) + std::f64::consts::PI) / std::f64::consts::TAU;
        let k = ((turn * HALO_SECTORS as f64) as usize).min(HALO_SECTORS - 1);
        sum[k] += p - floor(cu + dx, cv + dy);
        count[k] += 1;
    });
    let n: usize = count.iter().sum();
    if n == 0 {
        return None;
    }
    let mean = sum.iter().sum::<f64>() / n as f64 / max;
    let sectors = sum
        .iter()
        .zip(&count)
        .filter(|(_, &c)| c >= 4)
        .map(|(&s, &c)| s / c as f64 / max);
    let weakest = sectors.clone().fold(f64::INFINITY, f64::min);
    let strongest = sectors.fold(f64::NEG_INFINITY, f64::max);
    (weakest < HALO_MIN_SHARE * mean || strongest > mean / HALO_MIN_SHARE)
        .then_some([weakest, strongest, mean])
}

/// The pixels at distances [lo, hi] from (cu, cv), frame pixels.
struct Annulus {
    cu: f64,
    cv: f64,
    lo: f64,
    hi: f64,
}

impl Annulus {
    /// Calls `f(dx, dy, code)` for every pixel of the annulus inside `frame`, outside the
    /// columns `skip` says and inside the lens's image circle (at least 2 % of full scale),
    /// (dx, dy) its offset from the centre.
    fn visit(
        &self,
        frame: &RawFrame<'_>,
        skip: &dyn Fn(i64) -> bool,
        mut f: impl FnMut(f64, f64, f64),
    ) {
        let (fw, fh) = (i64::from(frame.width()), i64::from(frame.height()));
        let dark = 0.02 * f64::from(frame.format().max_value());
        let (x0, x1) = (
            (self.cu - self.hi).floor() as i64,
            (self.cu + self.hi).ceil() as i64,
        );
        let (y0, y1) = (
            (self.cv - self.hi).floor() as i64,
            (self.cv + self.hi).ceil() as i64,
        );
        for y in y0.max(0)..=y1.min(fh - 1) {
            for x in x0.max(0)..=x1.min(fw - 1) {
                if skip(x) {
                    continue;
                }
                let (dx, dy) = (x as f64 - self.cu, y as f64 - self.cv);
                let d = dx.hypot(dy);
                if d < self.lo || d > self.hi {
                    continue;
                }
                let p = f64::from(frame.pixel(x as u32, y as u32));
                if p >= dark {
                    f(dx, dy, p);
                }
            }
        }
    }
}

/// The plane a + b·(x − cu) + c·(y − cv) fitted (least squares, codes) to the pixels at
/// distances [lo, hi] from (cu, cv) outside the columns `skip` says.
fn sky_plane(
    frame: &RawFrame<'_>,
    cu: f64,
    cv: f64,
    lo: f64,
    hi: f64,
    skip: &dyn Fn(i64) -> bool,
) -> Option<[f64; 3]> {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut rhs = nalgebra::Vector3::<f64>::zeros();
    Annulus { cu, cv, lo, hi }.visit(frame, skip, |dx, dy, p| {
        let g = nalgebra::Vector3::new(1.0, dx, dy);
        m += g * g.transpose();
        rhs += g * p;
    });
    let p = m.try_inverse()? * rhs;
    p.iter().all(|v| v.is_finite()).then(|| [p.x, p.y, p.z])
}

/// The length of pixel `x`'s extent [x − ½, x + ½] inside [lo, hi].
fn overlap(x: f64, lo: f64, hi: f64) -> f64 {
    ((x + 0.5).min(hi) - (x - 0.5).max(lo)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests;
