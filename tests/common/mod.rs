//! Helpers shared by the integration tests: render a simulated frame and solve it.
#![allow(dead_code)]

use skycompass::angles::heading_diff_deg;
use skycompass::engine::{Engine, EngineConfig, FrameContext, HeadingSolution};
use skycompass::sim::{render, Camera, Scene};
use skycompass::sun::SunAngles;

/// An engine for a simulated camera at `fov_deg`.
pub fn engine_for(cam: &Camera, fov_deg: f64, cfg: Option<EngineConfig>) -> Engine {
    let mut cfg = cfg.unwrap_or_default();
    cfg.sensor = cam.sensor;
    cfg.fov_deg = fov_deg;
    Engine::new(cfg, None).expect("engine")
}

/// Renders the scene and solves it cold; returns the solution and the heading error (degrees)
/// of the chosen heading.
pub fn solve_scene(
    engine: &mut Engine,
    cam: &Camera,
    scene: &Scene,
    seed: u64,
) -> (HeadingSolution, f64) {
    let img = render(scene, cam, seed).expect("render");
    let frame = img.as_frame().expect("frame");
    let ctx = FrameContext {
        sun: Some(SunAngles {
            azimuth_deg: scene.sun.azimuth_deg,
            elevation_deg: scene.sun.elevation_deg,
        }),
        tilt: Some(scene.tilt),
        ..FrameContext::default()
    };
    let sol = engine.process(&frame, &ctx);
    let err = match sol.heading_deg {
        Some(h) => heading_diff_deg(h, scene.heading_deg),
        None => f64::NAN,
    };
    (sol, err)
}

/// Root mean square.
pub fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// What a run of the `skycompass` binary printed and how it exited.
pub struct Run {
    /// Exit code (None: killed by a signal).
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl Run {
    /// The stdout lines as JSON objects.
    pub fn lines(&self) -> Vec<serde_json::Value> {
        self.stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad JSON line {l:?}: {e}")))
            .collect()
    }
}

/// Runs the `skycompass` binary with `args` (without `RUST_LOG`), to completion.
pub fn skycompass<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("run skycompass");
    Run {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// A path as a command-line argument.
pub fn s(p: &std::path::Path) -> String {
    p.display().to_string()
}

/// The Python of the interoperability tests (`SKYCOMPASS_PYTHON`, which `scripts/test.sh` sets
/// to its virtual environment). Without it the calling test is skipped with a note, except
/// under CI, where that is a failure.
pub fn python() -> Option<String> {
    match std::env::var("SKYCOMPASS_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            assert!(
                std::env::var_os("CI").is_none(),
                "SKYCOMPASS_PYTHON is not set: run the tests through scripts/test.sh"
            );
            eprintln!("skipped: SKYCOMPASS_PYTHON not set (scripts/test.sh sets it)");
            None
        }
    }
}
