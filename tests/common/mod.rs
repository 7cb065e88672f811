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

/// The `reason` of a solution's failure as the publishers name it ("none" without one).
pub fn failure_reason(sol: &HeadingSolution) -> String {
    sol.error
        .as_ref()
        .and_then(|e| serde_json::to_value(e).ok())
        .and_then(|v| v["reason"].as_str().map(str::to_owned))
        .unwrap_or_else(|| "none".into())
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

/// The JSON lines a helper program printed, after checking that it succeeded (its standard
/// error is the failure message).
pub fn json_lines(out: &std::process::Output) -> Vec<serde_json::Value> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

/// What numpy reads in `.npy` files (`scripts/interop/check_npy.py`): one JSON object per
/// file with the header as numpy parses it, where the data starts, whether the header is the
/// one `np.save` writes for the array, and the values' bit patterns.
pub fn numpy_reads(py: &str, files: &[&std::path::Path]) -> Vec<serde_json::Value> {
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/check_npy.py");
    let out = std::process::Command::new(py)
        .arg(script)
        .args(files)
        .output()
        .expect("run python");
    let views = json_lines(&out);
    assert_eq!(views.len(), files.len());
    views
}

/// Asserts that numpy read `view` as a version 1.0, little-endian float64, C-order array of
/// `shape` holding exactly `values` (bit for bit), behind a header that ends on a 64-byte
/// boundary and is byte for byte the one numpy writes itself.
pub fn assert_numpy_read(view: &serde_json::Value, shape: &[usize], values: &[f64]) {
    let path = &view["path"];
    assert_eq!(view["version"], serde_json::json!([1, 0]), "{path}");
    assert_eq!(view["descr"], "<f8", "{path}");
    assert_eq!(view["fortran_order"], false, "{path}");
    assert_eq!(view["shape"], serde_json::json!(shape), "{path}");
    let offset = view["data_offset"].as_u64().expect("data_offset");
    assert_eq!(offset % 64, 0, "{path}: the data starts at byte {offset}");
    assert_eq!(
        view["header_as_numpy"], true,
        "{path}: the header differs from np.save's"
    );
    let bits: Vec<u64> = view["bits"]
        .as_array()
        .expect("float64 bits")
        .iter()
        .map(|b| b.as_u64().expect("a u64"))
        .collect();
    let want: Vec<u64> = values.iter().map(|v| v.to_bits()).collect();
    assert_eq!(bits.len(), want.len(), "{path}");
    for (i, (got, want)) in bits.iter().zip(&want).enumerate() {
        assert_eq!(
            got,
            want,
            "{path}: value {i} (C order) is {} in numpy, {} written",
            f64::from_bits(*got),
            f64::from_bits(*want)
        );
    }
}

/// Set in the copy of a test binary that runs inside a network namespace of its own.
pub const NETNS_CHILD: &str = "SKYCOMPASS_TEST_IN_NETNS";

/// Runs the test `test` of this binary again, alone, in a new user and network namespace
/// (`unshare -rn`, bounded by `timeout_s`), and checks that it passed there: returns false.
/// In that copy, returns true at once, for the test to set up the namespace and run.
pub fn in_own_network_namespace(test: &str, timeout_s: u32) -> bool {
    if std::env::var_os(NETNS_CHILD).is_some() {
        return true;
    }
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new("timeout")
        .args([&timeout_s.to_string(), "unshare", "-rn", "--"])
        .arg(exe)
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env(NETNS_CHILD, "1")
        .output()
        .expect("timeout/unshare");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    assert!(out.status.success(), "in the namespace: {text}");
    assert!(text.contains("1 passed"), "{text}");
    false
}

/// A script of `scripts/interop`.
pub fn interop_script(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts/interop")
        .join(name)
}

/// Renders `frames` (specs of `scripts/interop/render_sky.py`, the independent renderer) into
/// `dir` with `py`, the spec written to `dir/spec_file`; panics with the renderer's message when
/// it fails.
pub fn render_sky(py: &str, dir: &std::path::Path, spec_file: &str, frames: &[serde_json::Value]) {
    std::fs::create_dir_all(dir).unwrap();
    let spec = dir.join(spec_file);
    std::fs::write(&spec, serde_json::json!({ "frames": frames }).to_string()).unwrap();
    let out = std::process::Command::new(py)
        .arg(interop_script("render_sky.py"))
        .arg(&spec)
        .arg(dir)
        .output()
        .expect("run the renderer");
    assert!(
        out.status.success(),
        "render_sky.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A `solve` configuration for the PHX050S-P's frames binned `binning` × `binning`, as the
/// independent renderer writes them: the sensor's size and its 1.8 mm equidistant lens scaled
/// to the bins (the optical centre in the binned pixels' coordinates), with `extra` lines in
/// `[sensor]`.
pub fn binned_sensor_config(binning: u32, extra: &str) -> String {
    let f = 1.8e-3 / 3.45e-6 / f64::from(binning);
    let c = |x: f64| (x + 0.5) / f64::from(binning) - 0.5;
    format!(
        "[sensor]\nwidth = {}\nheight = {}\n{extra}\n[lens]\nmodel = \"equidistant\"\nf = {f}\ncx = {}\ncy = {}\n",
        2448 / binning / 2 * 2,
        2048 / binning / 2 * 2,
        c(1223.5),
        c(1023.5)
    )
}
