//! The disc finder on synthetic scenes: blooming, flare, glare, clouds and frame edges.

use super::*;
use crate::pixel::{PixelFormat, RawImage};

/// A synthetic scene: a sky of 0.3 full scale with a gradient, a glare halo around
/// (`cu`, `cv`) that saturates within `r_sat` pixels and falls off as 1/r², blooming
/// streaks along the disc's columns, ±1 code of noise, and what else the test adds.
struct Scene {
    cu: f64,
    cv: f64,
    r_sat: f64,
    streak_up: f64,
    streak_down: f64,
    extra: Vec<(f64, f64, f64, f64)>,
}

impl Scene {
    fn at(cu: f64, cv: f64) -> Self {
        Self {
            cu,
            cv,
            r_sat: 6.0,
            streak_up: 30.0,
            streak_down: 8.0,
            extra: Vec::new(),
        }
    }

    /// Light of a point at (x, y), full scale.
    fn light(&self, x: f64, y: f64) -> f64 {
        let mut v = 0.3 + 0.0005 * (x - 100.0) - 0.0003 * (y - 100.0);
        if self.r_sat > 0.0 {
            let r = (x - self.cu).hypot(y - self.cv);
            v += 0.75 * (self.r_sat / r.max(0.3 * self.r_sat)).powi(2);
            // The disc's columns bloom, more upward than downward.
            if (x - self.cu).abs() <= 0.3 * self.r_sat
                && y >= self.cv - self.r_sat - self.streak_up
                && y <= self.cv + self.r_sat + self.streak_down
            {
                v = 2.0;
            }
        }
        for &(u, vv, r, level) in &self.extra {
            if (x - u).hypot(y - vv) <= r {
                v = v.max(level);
            }
        }
        v
    }

    fn render(&self, w: u32, h: u32) -> RawImage {
        render_light(&|x, y| self.light(x, y), w, h)
    }
}

/// A `w` × `h` Mono8 frame of `light` (full scale), each pixel the mean over a 4×4 grid of
/// sample points, with ±1 code of noise.
fn render_light(light: &dyn Fn(f64, f64) -> f64, w: u32, h: u32) -> RawImage {
    let mut state = 12345u64;
    let mut px = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            // The pixel's mean over a 4×4 grid of sample points.
            let mut s = 0.0;
            for k in 0..16 {
                let (dx, dy) = (((k % 4) as f64 - 1.5) / 4.0, ((k / 4) as f64 - 1.5) / 4.0);
                s += light(f64::from(x) + dx, f64::from(y) + dy).min(1.5);
            }
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = ((state >> 33) % 3) as f64 - 1.0;
            px.push((s / 16.0 * 255.0 + noise).round().clamp(0.0, 255.0) as u16);
        }
    }
    RawImage::from_u16(w, h, PixelFormat::Mono8, &px).unwrap()
}

fn search(img: &RawImage, u: f64, v: f64, half: f64) -> DiscSearch {
    let frame = img.as_frame().unwrap();
    let win = DiscWindow {
        u,
        v,
        half_size_px: half,
    };
    find_sun_disc(
        &frame,
        &[win],
        &DiscLimits::default(),
        &mut DiscScratch::default(),
    )
}

#[test]
fn a_blooming_disc_is_located_to_a_twentieth_of_a_pixel() {
    let mut worst = 0.0f64;
    for k in 0..12 {
        let (cu, cv) = (95.0 + 0.37 * k as f64, 104.0 + 0.23 * k as f64);
        let img = Scene::at(cu, cv).render(200, 200);
        let DiscSearch::Found(f) = search(&img, 100.0, 100.0, 60.0) else {
            panic!("disc {k} not found: {:?}", search(&img, 100.0, 100.0, 60.0));
        };
        assert!(f.streak_columns >= 2, "{f:?}");
        worst = worst.max((f.u - cu).hypot(f.v - cv));
    }
    // The streaks run 30 pixels up and 8 down: their own centroid lies 11 pixels up.
    assert!(worst < 0.05, "worst centre error {worst:.3} px");
}

#[test]
fn a_flare_ghost_and_a_reflection_are_not_the_sun() {
    // A saturated ghost mirrored through the centre, in a window of its own: the disc
    // with glare wins.
    let mut scene = Scene::at(60.3, 70.6);
    scene.extra.push((140.0, 130.0, 8.0, 1.2));
    let img = scene.render(200, 200);
    let frame = img.as_frame().unwrap();
    let wins = [
        DiscWindow {
            u: 62.0,
            v: 68.0,
            half_size_px: 40.0,
        },
        DiscWindow {
            u: 138.0,
            v: 132.0,
            half_size_px: 40.0,
        },
    ];
    let got = find_sun_disc(
        &frame,
        &wins,
        &DiscLimits::default(),
        &mut DiscScratch::default(),
    );
    let DiscSearch::Found(f) = got else {
        panic!("{got:?}")
    };
    assert!((f.u - 60.3).hypot(f.v - 70.6) < 0.05, "{f:?}");
    // The ghost alone (the sun hidden), and a reflection (a hard-edged saturated spot)
    // alone: refused, not found.
    let mut ghost = Scene::at(0.0, 0.0);
    ghost.r_sat = 0.0;
    ghost.extra.push((100.0, 100.0, 8.0, 1.2));
    match search(&ghost.render(200, 200), 100.0, 100.0, 40.0) {
        DiscSearch::Rejected(why) => {
            assert!(matches!(why, DiscRejection::NoGlare { .. }), "{why}")
        }
        other => panic!("{other:?}"),
    }
    let mut glint = Scene::at(0.0, 0.0);
    glint.r_sat = 0.0;
    glint.extra.push((100.0, 100.0, 2.0, 1.5));
    assert!(matches!(
        search(&glint.render(200, 200), 100.0, 100.0, 40.0),
        DiscSearch::Rejected(_)
    ));
}

#[test]
fn a_clear_sky_without_the_disc_and_a_bright_cloud_give_no_disc() {
    let mut clear = Scene::at(0.0, 0.0);
    clear.r_sat = 0.0;
    assert_eq!(
        search(&clear.render(200, 200), 100.0, 100.0, 60.0),
        DiscSearch::NotFound
    );
    // A bright, saturated cloud: overlapping blobs, larger than a disc and not round.
    let mut cloud = Scene::at(0.0, 0.0);
    cloud.r_sat = 0.0;
    for k in 0..6 {
        let k = f64::from(k);
        cloud
            .extra
            .push((70.0 + 12.0 * k, 100.0 + 6.0 * (k * 1.3).sin(), 9.0, 1.3));
    }
    match search(&cloud.render(200, 200), 100.0, 100.0, 60.0) {
        DiscSearch::Rejected(why) => assert!(
            matches!(
                why,
                DiscRejection::NotRound { .. } | DiscRejection::TooWide { .. }
            ),
            "{why}"
        ),
        other => panic!("{other:?}"),
    }
    // A saturated region larger than the window (the older simulator's sun, a sky
    // overexposed around it) is no disc.
    let mut big = Scene::at(100.0, 100.0);
    big.r_sat = 45.0;
    match search(&big.render(200, 200), 100.0, 100.0, 30.0) {
        DiscSearch::Rejected(why) => {
            assert!(matches!(why, DiscRejection::TooWide { .. }), "{why}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_clouds_saturated_crest_beside_a_crack_or_on_a_ridge_is_not_the_disc() {
    // A bright cloud (0.7 of full scale) whose crest, a round bump, saturates within
    // about 4.5 pixels; a crack of clear sky (down to 0.35, 4 pixels wide) runs past it 9
    // pixels to its right, between it and the next cloud cell. Round, every channel
    // clipped, symmetric, brighter just outside than farther out: only the glare's sides
    // tell it from the disc, whose halo goes all around.
    let crest = |x: f64, y: f64| {
        let (dx, dy) = (x - 100.0, y - 100.0);
        let crack = (-((dx - 9.0) / 2.0).powi(2)).exp();
        0.7 - 0.35 * crack + 0.4 * (-(dx * dx + dy * dy) / 72.0).exp()
    };
    match search(&render_light(&crest, 200, 200), 100.0, 100.0, 40.0) {
        DiscSearch::Rejected(why) => {
            assert!(matches!(why, DiscRejection::UnevenGlare { .. }), "{why}");
            assert!(why.to_string().contains("a bright cloud"), "{why}");
        }
        other => panic!("{other:?}"),
    }
    // A crest that runs on along a ridge (a cloud's bright rim, lit from the sun's side):
    // its saturated core round enough, its glare strong along the ridge and weak across.
    let ridge = |x: f64, y: f64| {
        let (dx, dy) = (x - 100.0, y - 100.0);
        let (along, across) = ((dx + dy) / 2f64.sqrt(), (dx - dy) / 2f64.sqrt());
        0.7 + 0.4 * (-(along * along / 300.0 + across * across / 50.0)).exp()
    };
    match search(&render_light(&ridge, 200, 200), 100.0, 100.0, 40.0) {
        DiscSearch::Rejected(why) => {
            assert!(matches!(why, DiscRejection::UnevenGlare { .. }), "{why}");
        }
        other => panic!("{other:?}"),
    }
    // The disc with its glare through a thin cloud of the same brightness, the crack
    // beyond its glare: found.
    let mut disc = Scene::at(100.0, 100.0);
    disc.streak_up = 0.0;
    disc.streak_down = 0.0;
    let lit = |x: f64, y: f64| {
        let crack = (-(((x - 100.0) - 50.0) / 2.0).powi(2)).exp();
        disc.light(x, y) + 0.4 - 0.35 * crack
    };
    match search(&render_light(&lit, 200, 200), 100.0, 100.0, 40.0) {
        DiscSearch::Found(fix) => {
            assert!((fix.u - 100.0).hypot(fix.v - 100.0) < 0.3, "{fix:?}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bright_polarized_sky_that_clips_some_channels_is_not_the_disc() {
    // No disc: a bright patch of polarized sky with a glare-like rise toward its centre,
    // where three of the four channels clip and the one across its E-vector (each unit's
    // lower right) stays below full scale, as in the circumsolar sky of an overexposed
    // frame: one round, connected saturated region with a hole in every unit.
    let sc = Scene {
        r_sat: 0.0,
        ..Scene::at(100.0, 100.0)
    };
    let img = sc.render(200, 200);
    let mut px: Vec<u16> = (0..200 * 200)
        .map(|i| img.as_frame().unwrap().pixel(i % 200, i / 200))
        .collect();
    for y in 0..200u32 {
        for x in 0..200u32 {
            let r = (f64::from(x) - 100.0).hypot(f64::from(y) - 100.0);
            let glare = (200.0 * (4.0 / r.max(4.0)).powi(2)) as u16;
            let i = (y * 200 + x) as usize;
            px[i] = if r <= 6.0 && (x % 2 == 0 || y % 2 == 0) {
                255
            } else {
                (px[i] + glare).min(250)
            };
        }
    }
    let img = RawImage::from_u16(200, 200, PixelFormat::Mono8, &px).unwrap();
    match search(&img, 100.0, 100.0, 60.0) {
        DiscSearch::Rejected(DiscRejection::Partial { share }) => assert_eq!(share, 0.0),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_disc_at_the_frame_edge_is_refused() {
    let img = Scene::at(3.0, 100.0).render(200, 200);
    match search(&img, 10.0, 100.0, 30.0) {
        DiscSearch::Rejected(why) => assert_eq!(why, DiscRejection::FrameEdge),
        other => panic!("{other:?}"),
    }
}
