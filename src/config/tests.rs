use super::*;
use crate::calibration::Calibration;
use crate::engine::EngineConfig;
use crate::formats::nmea::{Talker, ThsMode};
use crate::geometry::sun::Position;
use crate::measure::Readout;
use crate::optics::{Lens, MAX_SENSOR_SIDE_PX};
use crate::pixel::{FormatName, PixelFormat};
use crate::sensor::SensorGeometry;
use crate::sky::ModelKind;
use crate::stokes::{AngleDirection, MosaicLayout};
use std::net::SocketAddr;

fn parse(text: &str) -> Result<Config, ConfigError> {
    Config::from_toml_str(text, "test.toml")
}

fn assert_engine_eq(a: &EngineConfig, b: &EngineConfig) {
    assert_eq!(a.sensor, b.sensor);
    assert_eq!(a.fov_deg, b.fov_deg);
    assert_eq!(a.filter, b.filter);
    assert_eq!(a.min_units, b.min_units);
    assert_eq!(a.max_residual_deg, b.max_residual_deg);
    assert_eq!(a.ambiguity_min_contrast, b.ambiguity_min_contrast);
    assert_eq!(a.solver, b.solver);
}

#[test]
fn defaults_equal_the_engine_defaults() {
    let e = Config::default().engine_config().unwrap();
    assert_engine_eq(&e, &EngineConfig::default());
    let empty = parse("").unwrap();
    assert_eq!(empty, Config::default());
    assert_eq!(Config::default().load_calibration().unwrap(), None);
    assert_eq!(Config::default().position(), None);
}

#[test]
fn bundled_file_equals_the_defaults() {
    let cfg = Config::bundled().unwrap();
    // The bundled file writes every lens key of the default model.
    let expect = Config {
        lens: LensSection::from_lens(&Lens::default_phx050s_fe185()),
        ..Config::default()
    };
    assert_eq!(cfg, expect);
    assert_engine_eq(&cfg.engine_config().unwrap(), &EngineConfig::default());
}

#[test]
fn serialized_config_round_trips() {
    let mut cfg = Config::default();
    cfg.sensor.width = 612;
    cfg.sensor.height = 512;
    cfg.sensor.pixel_format = Some(PixelFormat::Mono12.into());
    cfg.lens = LensSection::from_lens(&crate::sim::scale_lens(&Lens::default_phx050s_fe185(), 4));
    cfg.location = Some(LocationSection {
        lat: 48.1,
        lon: 11.6,
        alt: 500.0,
    });
    let text = cfg.to_toml_string().unwrap();
    assert_eq!(parse(&text).unwrap(), cfg);
}

#[test]
fn unknown_keys_are_refused_with_their_name() {
    for (text, name) in [
        ("[optics]\nfov = 60.0\n", "fov"),
        ("[sensor]\nwidht = 2448\n", "widht"),
        ("[solver.bounds]\nk3 = [0.5, 2.0]\n", "k3"),
        ("[lens]\nmodel = \"equidistant\"\nfocal = 3.0\n", "focal"),
        ("[weather]\nsunny = true\n", "weather"),
        ("top_level = 1\n", "top_level"),
    ] {
        let msg = parse(text).unwrap_err().to_string();
        assert!(msg.contains(name) && msg.contains("unknown field"), "{msg}");
        assert!(msg.starts_with("test.toml: "), "{msg}");
    }
    assert_eq!(
        parse("[optics]\nfov = 60.0\n").unwrap_err().to_string(),
        "test.toml: line 2, column 1: unknown field `fov`, expected `fov_deg`"
    );
    let msg = parse("[polarizer]\nangle_direction = \"sideways\"\n")
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("sideways") && msg.contains("counter-clockwise"),
        "{msg}"
    );
    let msg = parse("[solver]\nmodel = \"mie\"\n")
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("mie") && msg.contains("improved-berry"),
        "{msg}"
    );
}

#[test]
fn range_errors_name_the_key() {
    let cases = [
        (
            "[optics]\nfov_deg = 200.0\n",
            "optics.fov_deg",
            "optics.fov_deg = 200: must be in (0, 180]",
        ),
        (
            "[optics]\nfov_deg = 0.0\n",
            "optics.fov_deg",
            "must be in (0, 180]",
        ),
        (
            "[solver.bounds]\na = [0.5, 0.3]\n",
            "solver.bounds.a",
            "solver.bounds.a: min 0.5 is above max 0.3",
        ),
        (
            "[solver.bounds]\nk1 = [-1.0, 2.0]\n",
            "solver.bounds.k1",
            "solver.bounds.k1: min -1 must be in",
        ),
        (
            "[solver.bounds]\nsun_elevation_deg = [10.0, 95.0]\n",
            "solver.bounds.sun_elevation_deg",
            "max 95",
        ),
        (
            "[sensor]\nwidth = 2447\n",
            "sensor.width",
            "sensor.width = 2447: must be even",
        ),
        (
            "[sensor]\nheight = 0\n",
            "sensor.height",
            "sensor.height = 0",
        ),
        (
            "[quality]\ndop_floor = 1.5\n",
            "quality.dop_floor",
            "quality.dop_floor = 1.5: must be in [0, 1]",
        ),
        (
            "[quality]\nmin_units = 3\n",
            "quality.min_units",
            "quality.min_units = 3",
        ),
        (
            "[quality]\nmax_residual_deg = -1.0\n",
            "quality.max_residual_deg",
            "(0, 90]",
        ),
        (
            "[solver]\nmax_iterations = 0\n",
            "solver.max_iterations",
            "solver.max_iterations = 0",
        ),
        (
            "[solver.search]\nsun_elevations_deg = []\n",
            "solver.search.sun_elevations_deg",
            "at least one",
        ),
        (
            "[mount]\nyaw_offset_deg = nan\n",
            "mount.yaw_offset_deg",
            "NaN",
        ),
        (
            "[location]\nlat = 91.0\nlon = 0.0\n",
            "location.lat",
            "location.lat = 91",
        ),
        (
            "[location]\nlat = 21.3\nlon = 202.2\n",
            "location.lon",
            "write -157.8",
        ),
        (
            "[inputs]\nattitude_max_gap_s = -1.0\n",
            "inputs.attitude_max_gap_s",
            "must be in [0, 10]",
        ),
        (
            "[lens]\nf = -3.0\n",
            "lens.f",
            "lens.f: lens parameter f = -3 must be a positive",
        ),
        (
            "[lens]\nmodel = \"fisheye\"\nk = [0.0, 0.0, inf, 0.0]\n",
            "lens.k",
            "k[2] = inf",
        ),
        (
            "[lens]\nmodel = \"fisheye\"\nk1 = 0.1\n",
            "lens.k1",
            "not a parameter of the fisheye lens model",
        ),
        (
            "[lens]\nmodel = \"pinhole\"\nf = 500.0\n",
            "lens.f",
            "not a parameter of the pinhole",
        ),
        (
            "[lens]\ncx = 5000.0\n",
            "lens.cx",
            "lens.cx = 5000: the principal point must lie on the 2448×2048 sensor",
        ),
        (
            "[calibration]\nfile = \"\"\n",
            "calibration.file",
            "calibration.file: is empty",
        ),
    ];
    // Polygons past the caps are refused before any is filled.
    let triangle = "[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]";
    let polygons = |n: usize| vec![triangle; n].join(", ");
    let many = format!("[mask]\npolygons = [{}]\n", polygons(65));
    let ring: Vec<String> = (0..4097)
        .map(|k| format!("[{}.0, 1.0]", k % 2000))
        .collect();
    let long = format!("[mask]\npolygons = [[{}]]\n", ring.join(", "));
    let caps = [
        (many.as_str(), "mask.polygons: 65 polygons, at most 64"),
        (
            long.as_str(),
            "mask.polygons: 4097 vertices in all, at most 4096",
        ),
    ];
    let cases = cases
        .into_iter()
        .chain(caps.iter().map(|&(t, w)| (t, "mask.polygons", w)));
    for (text, key, want) in cases {
        let err = parse(text).unwrap_err();
        assert_eq!(err.key(), Some(key), "{text}: {err}");
        let msg = err.to_string();
        assert!(msg.contains(want), "{text}: {msg}");
        assert!(msg.starts_with("test.toml: "), "{msg}");
    }
    // validate() alone has no origin.
    let mut cfg = Config::default();
    cfg.optics.fov_deg = 200.0;
    assert_eq!(
        cfg.validate().unwrap_err().to_string(),
        "optics.fov_deg = 200: must be in (0, 180]"
    );
    assert!(cfg.engine_config().is_err());
}

#[test]
fn lens_models_build_their_lens() {
    let cfg = parse(
        "[lens]\nmodel = \"fisheye\"\nfx = 520.0\nfy = 521.0\ncx = 1220.0\ncy = 1020.0\nk = [0.01, -0.002, 0.0, 0.0]\n",
    )
    .unwrap();
    assert_eq!(
        cfg.engine_config().unwrap().sensor.lens,
        Lens::Fisheye {
            fx: 520.0,
            fy: 521.0,
            cx: 1220.0,
            cy: 1020.0,
            k: [0.01, -0.002, 0.0, 0.0]
        }
    );
    let cfg = parse(
        "[lens]\nmodel = \"pinhole\"\nfx = 800.0\nfy = 780.0\ncx = 1200.0\ncy = 1000.0\nk1 = -0.1\np2 = 0.001\n",
    )
    .unwrap();
    assert_eq!(
        cfg.engine_config().unwrap().sensor.lens,
        Lens::Pinhole {
            fx: 800.0,
            fy: 780.0,
            cx: 1200.0,
            cy: 1000.0,
            k1: -0.1,
            k2: 0.0,
            p1: 0.0,
            p2: 0.001,
            k3: 0.0
        }
    );
    for lens in [
        Lens::default_phx050s_fe185(),
        Lens::Fisheye {
            fx: 1.0,
            fy: 2.0,
            cx: 3.0,
            cy: 4.0,
            k: [0.1, 0.2, 0.3, 0.4],
        },
    ] {
        assert_eq!(LensSection::from_lens(&lens).to_lens().unwrap(), lens);
    }
}

#[test]
fn other_sections_reach_the_engine() {
    let cfg = parse(
        "[sensor]\nwidth = 1224\nheight = 1024\nreverse_x = true\n\
         [polarizer]\nangle_direction = \"clockwise\"\n\
         [lens]\ncx = 611.5\ncy = 511.5\n\
         [optics]\nfov_deg = 51.8\n[mount]\nyaw_offset_deg = 90.0\n\
         [solver]\nmodel = \"berry\"\nmax_iterations = 12\nsubsample_units = 500\n\
         [solver.bounds]\na = [0.1, 0.4]\nsun_elevation_deg = [5.0, 80.0]\n\
         [quality]\ndop_floor = 0.05\ndark_floor = 0.02\nmin_units = 50\nmax_residual_deg = 10.0\nambiguity_min_contrast = 0.1\n\
         [location]\nlat = 48.1\nlon = 11.6\n",
    )
    .unwrap();
    let e = cfg.engine_config().unwrap();
    assert_eq!((e.sensor.width, e.sensor.height), (1224, 1024));
    assert_eq!(
        e.sensor.layout,
        MosaicLayout::for_readout(AngleDirection::Clockwise, true, false)
    );
    assert_eq!(
        e.sensor.readout,
        Some(Readout {
            reverse_x: true,
            ..Readout::full(1224, 1024)
        })
    );
    assert_eq!(e.fov_deg, 51.8);
    assert_eq!(e.sensor.mount_yaw_offset_deg, 90.0);
    assert_eq!(e.solver.model, ModelKind::Berry);
    assert_eq!(e.solver.max_iterations, 12);
    assert_eq!(e.solver.subsample_units, 500);
    assert_eq!(e.solver.bounds.a, (0.1, 0.4));
    assert_eq!(e.solver.bounds.beta.1, 80f64.to_radians());
    assert_eq!(e.filter.dop_floor, 0.05);
    assert_eq!(e.filter.dark_floor, 0.02);
    assert_eq!(e.min_units, 50);
    assert_eq!(e.max_residual_deg, 10.0);
    assert_eq!(e.ambiguity_min_contrast, 0.1);
    assert_eq!(
        cfg.position(),
        Some(Position {
            lat: 48.1,
            lon: 11.6,
            alt: 0.0
        })
    );
}

#[test]
fn a_sensor_geometry_written_into_the_file_comes_back() {
    let mut sim = crate::sim::Camera::phx050s(4).sensor;
    sim.mount_yaw_offset_deg = 12.5;
    let mirrored =
        parse("[sensor]\nreverse_y = true\n[polarizer]\nangle_direction = \"clockwise\"\n")
            .unwrap()
            .sensor_geometry()
            .unwrap();
    for g in [sim, mirrored, SensorGeometry::default()] {
        let mut cfg = Config::default();
        cfg.set_sensor_geometry(&g).unwrap();
        assert_eq!(parse(&cfg.to_toml_string().unwrap()).unwrap(), cfg);
        assert_eq!(cfg.sensor_geometry().unwrap(), g);
    }
    assert_eq!(mirrored.layout.e_vector_sign, 1.0);
    let roi = SensorGeometry {
        width: 1200,
        readout: Some(Readout {
            offset_x: 600,
            ..Readout::full(2448, 2048)
        }),
        ..SensorGeometry::default()
    };
    let e = Config::default().set_sensor_geometry(&roi).unwrap_err();
    assert_eq!(e.key(), Some("sensor"), "{e}");
    assert!(e.to_string().contains("region of interest"), "{e}");
    // A mirrored image taken as delivered (the angles' sense mirrored too) is no sensor.
    let delivered = SensorGeometry {
        layout: MosaicLayout::new(AngleDirection::CounterClockwise, true, false),
        ..SensorGeometry::default()
    };
    let e = Config::default()
        .set_sensor_geometry(&delivered)
        .unwrap_err();
    assert_eq!(e.key(), Some("polarizer.angle_direction"), "{e}");
}

#[test]
fn calibration_path_is_relative_to_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut cal = Calibration::default();
    cal.units
        .insert((3, 4), crate::calibration::UnitErrors::NOMINAL);
    cal.save(&dir.path().join("cal.npy")).unwrap();
    let path = dir.path().join("c.toml");
    std::fs::write(&path, "[calibration]\nfile = \"cal.npy\"\n").unwrap();
    let cfg = Config::load(&path).unwrap();
    assert_eq!(cfg.calibration.file, Some(dir.path().join("cal.npy")));
    assert_eq!(cfg.load_calibration().unwrap(), Some(cal));

    std::fs::write(&path, "[calibration]\nfile = \"missing.npy\"\n").unwrap();
    let msg = Config::load(&path)
        .unwrap()
        .load_calibration()
        .unwrap_err()
        .to_string();
    assert!(msg.contains("missing.npy"), "{msg}");

    let msg = Config::load(&dir.path().join("nope.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("nope.toml") && msg.contains("cannot read"),
        "{msg}"
    );
}

/// The bounds of one numeric key: the smallest and largest accepted value, whether each
/// end is open (the end itself refused), and other keys that must be set with it.
struct KeyBounds {
    key: &'static str,
    /// Element of an array value (`[min, max]` ranges, lists).
    index: Option<usize>,
    lo: f64,
    hi: f64,
    open: (bool, bool),
    integer: bool,
    with: &'static [(&'static str, f64)],
}

const fn float(key: &'static str, lo: f64, hi: f64, open: (bool, bool)) -> KeyBounds {
    KeyBounds {
        key,
        index: None,
        lo,
        hi,
        open,
        integer: false,
        with: &[],
    }
}

const fn int(key: &'static str, lo: f64, hi: f64) -> KeyBounds {
    KeyBounds {
        key,
        index: None,
        lo,
        hi,
        open: (false, false),
        integer: true,
        with: &[],
    }
}

const fn at(mut b: KeyBounds, index: usize) -> KeyBounds {
    b.index = Some(index);
    b
}

const fn with(mut b: KeyBounds, with: &'static [(&'static str, f64)]) -> KeyBounds {
    b.with = with;
    b
}

fn all_key_bounds() -> Vec<KeyBounds> {
    const CLOSED: (bool, bool) = (false, false);
    const OPEN_LO: (bool, bool) = (true, false);
    const OPEN: (bool, bool) = (true, true);
    let units = MAX_UNITS as f64;
    let side = f64::from(MAX_SENSOR_SIDE_PX);
    let mut v = vec![
        // A sensor of 2 pixels needs its principal point on it.
        with(
            int("sensor.width", 2.0, side),
            &[("lens.cx", 0.5), ("lens.cy", 0.5), ("sensor.height", 2.0)],
        ),
        with(
            int("sensor.height", 2.0, side),
            &[("lens.cx", 0.5), ("lens.cy", 0.5), ("sensor.width", 2.0)],
        ),
        float("lens.f", 0.0, MAX_FOCAL_PX, OPEN_LO),
        float("lens.cx", -0.5, 2447.5, CLOSED),
        float("lens.cy", -0.5, 2047.5, CLOSED),
        float("optics.fov_deg", 0.0, 180.0, OPEN_LO),
        float("mount.yaw_offset_deg", -360.0, 360.0, CLOSED),
        int("solver.max_iterations", 1.0, MAX_ITERATIONS as f64),
        int("solver.subsample_units", 1.0, units),
        float("solver.search.chi_step_deg", MIN_CHI_STEP_DEG, 90.0, CLOSED),
        at(
            float("solver.search.sun_elevations_deg", -10.0, 90.0, CLOSED),
            0,
        ),
        float("solver.start.a", 0.0, 10.0, CLOSED),
        float("solver.start.k1", 0.01, 100.0, CLOSED),
        float("solver.start.k2", 0.01, 100.0, CLOSED),
        float("quality.dop_floor", 0.0, 1.0, CLOSED),
        float("quality.dark_floor", 0.0, 1.0, CLOSED),
        float(
            "quality.edge_sigmas",
            crate::config::engine::MIN_EDGE_SIGMAS,
            crate::config::engine::MAX_EDGE_SIGMAS,
            CLOSED,
        ),
        int("quality.min_units", 10.0, units),
        float("quality.max_residual_deg", 0.0, 90.0, OPEN_LO),
        float("quality.ambiguity_min_contrast", 0.0, 10.0, CLOSED),
        float("quality.huber_threshold", 0.5, 1e6, CLOSED),
        float("quality.sun_elevation_tolerance_deg", 0.0, 90.0, CLOSED),
        float("quality.min_lit_fraction", 0.0, 1.0, CLOSED),
        float("quality.min_similarity", 0.0, 1.0, CLOSED),
        float("quality.cloud_coherence_min", 0.0, 1.0, CLOSED),
        float("quality.obstruction_dim_fraction", 0.0, 1.0, CLOSED),
        float("quality.cloud_dop_fraction", 0.0, 1.0, CLOSED),
        float("quality.min_usable_sky_fraction", 0.0, 1.0, CLOSED),
        float("quality.max_residual_chi2", 0.0, 1e9, OPEN_LO),
        float("sun_disc.sigma_px", 0.01, 100.0, CLOSED),
        int("tracking.max_gap_frames", 0.0, 100_000.0),
        int("tracking.cold_search_interval_frames", 1.0, 100_000.0),
        float("sensor.full_well_e", 1.0, 1e9, CLOSED),
        float("sensor.read_noise_e", 0.0, 1e6, CLOSED),
        float("solver.k_prior_sigma", 0.0, 100.0, CLOSED),
        float("source.replay.rate_hz", 0.001, 10_000.0, CLOSED),
        float("source.simulator.rate_hz", 0.001, 1000.0, CLOSED),
        int("source.simulator.frames", 1.0, 1000.0),
        int("source.simulator.scale", 1.0, 16.0),
        float("source.simulator.heading_deg", -360.0, 360.0, CLOSED),
        float("source.simulator.heading_step_deg", -180.0, 180.0, CLOSED),
        float("source.camera.exposure_us", 0.0, 1e7, OPEN_LO),
        at(
            float("source.camera.exposure_range_us", 0.0, 50_000.0, OPEN),
            0,
        ),
        at(
            float("source.camera.exposure_range_us", 20.0, 1e7, OPEN_LO),
            1,
        ),
        float("source.camera.auto_exposure_target", 0.05, 1.0, OPEN),
        float("source.camera.gain_db", 0.0, 48.0, CLOSED),
        float("source.camera.frame_rate_hz", 0.0, 1000.0, OPEN_LO),
        int("source.camera.packet_size", 576.0, 16_384.0),
        int(
            "source.camera.packet_delay_ns",
            0.0,
            f64::from(crate::daemon_config::MAX_PACKET_DELAY_NS),
        ),
        int(
            "source.camera.socket_buffer_bytes",
            0.0,
            f64::from(crate::daemon_config::MAX_SOCKET_BUFFER_BYTES),
        ),
        int("source.camera.stream_buffers", 2.0, 64.0),
        float("source.camera.frame_timeout_s", 0.0, 600.0, OPEN_LO),
        at(
            float("source.camera.reconnect_backoff_s", 0.0, 10.0, OPEN_LO),
            0,
        ),
        at(
            float("source.camera.reconnect_backoff_s", 0.5, 3600.0, CLOSED),
            1,
        ),
        int("pipeline.queue_depth", 1.0, 64.0),
        float("publish.stale_after_s", 0.0, 3600.0, OPEN_LO),
        int("publish.ros2.domain_id", 0.0, 232.0),
        int("publish.ros2.history_depth", 1.0, 1000.0),
        float("publish.ros2.attitude_std_deg", 0.0, 90.0, OPEN_LO),
        float("publish.ros2.diagnostics_period_s", 0.0, 60.0, CLOSED),
        int("publish.foxglove.message_backlog", 1.0, 1024.0),
        float("inputs.max_age_s", 0.0, 3600.0, OPEN_LO),
        float("inputs.attitude_max_gap_s", 0.0, 10.0, CLOSED),
        with(
            float("location.lat", -90.0, 90.0, CLOSED),
            &[("location.lon", 0.0)],
        ),
        with(
            float("location.lon", -180.0, 180.0, CLOSED),
            &[("location.lat", 0.0)],
        ),
        with(
            float("location.alt", -1000.0, 100_000.0, CLOSED),
            &[("location.lat", 0.0), ("location.lon", 0.0)],
        ),
    ];
    for (key, lo, hi) in [
        ("solver.bounds.a", 0.0, 10.0),
        ("solver.bounds.k1", 0.01, 100.0),
        ("solver.bounds.k2", 0.01, 100.0),
        ("solver.bounds.sun_elevation_deg", -10.0, 90.0),
    ] {
        // Each end of a range may reach its limit; the other end stays where it is.
        let (d_lo, d_hi) = match key {
            "solver.bounds.a" => (0.0, 0.6),
            "solver.bounds.sun_elevation_deg" => (-10.0, 88.0),
            _ => (0.5, 2.0),
        };
        v.push(at(float(key, lo, d_hi, CLOSED), 0));
        v.push(at(float(key, d_lo, hi, CLOSED), 1));
    }
    v
}

/// Sets the dotted `key` (creating tables on the way) to `value`, or its `index`-th element.
fn set_key(root: &mut toml::Table, key: &str, index: Option<usize>, value: toml::Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap();
    let mut t = root;
    for p in parts {
        t = t
            .entry(p)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .unwrap();
    }
    match index {
        None => {
            t.insert(last.to_string(), value);
        }
        Some(i) => {
            let arr = t.get_mut(last).and_then(|v| v.as_array_mut()).unwrap();
            arr[i] = value;
        }
    }
}

fn number(v: f64, integer: bool) -> toml::Value {
    if integer {
        toml::Value::Integer(v as i64)
    } else {
        toml::Value::Float(v)
    }
}

/// Numeric keys of a TOML table, dotted, with arrays of numbers counted once.
fn numeric_keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => numeric_keys(sub, &key, out),
            toml::Value::Integer(_) | toml::Value::Float(_) => out.push(key),
            toml::Value::Array(a)
                if a.iter()
                    .any(|e| matches!(e, toml::Value::Integer(_) | toml::Value::Float(_))) =>
            {
                out.push(key)
            }
            _ => {}
        }
    }
}

#[test]
fn every_numeric_key_is_accepted_at_its_bounds_and_refused_past_them() {
    let bundled: toml::Table = DEFAULT_TOML.parse().unwrap();
    let specs = all_key_bounds();
    // Every numeric key of the documented file has its bounds here (the commented
    // [location] keys are listed too).
    let mut keys = Vec::new();
    numeric_keys(&bundled, "", &mut keys);
    // `seed` takes any u64 (the file format cannot write past i64::MAX anyway).
    keys.retain(|k| k != "source.simulator.seed");
    for k in &keys {
        assert!(
            specs.iter().any(|s| s.key == k),
            "{k} has no bounds in the test"
        );
    }
    let try_value = |spec: &KeyBounds, v: f64| {
        let mut t = bundled.clone();
        for &(k, w) in spec.with {
            let integer = matches!(k, "sensor.width" | "sensor.height");
            set_key(&mut t, k, None, number(w, integer));
        }
        set_key(&mut t, spec.key, spec.index, number(v, spec.integer));
        Config::from_toml_str(&t.to_string(), "walk.toml")
    };
    for spec in &specs {
        let step = |end: f64| {
            if !spec.integer {
                (end.abs() * 1e-6).max(1e-9)
            } else if spec.key.starts_with("sensor.") {
                // Sensor sides move in whole polarizer units.
                2.0
            } else {
                1.0
            }
        };
        let (lo_in, lo_out) = if spec.open.0 {
            (spec.lo + step(spec.lo), spec.lo)
        } else {
            (spec.lo, spec.lo - step(spec.lo))
        };
        let (hi_in, hi_out) = if spec.open.1 {
            (spec.hi - step(spec.hi), spec.hi)
        } else {
            (spec.hi, spec.hi + step(spec.hi))
        };
        for v in [lo_in, hi_in] {
            if let Err(e) = try_value(spec, v) {
                panic!("{}[{:?}] = {v} refused: {e}", spec.key, spec.index);
            }
        }
        for v in [lo_out, hi_out] {
            match try_value(spec, v) {
                Ok(_) => panic!("{}[{:?}] = {v} accepted", spec.key, spec.index),
                // Past an unsigned key's zero the file cannot even be parsed.
                Err(ConfigError::Parse { message, .. }) => {
                    assert!(v < 0.0 && spec.integer, "{}: {message}", spec.key)
                }
                Err(e) => assert_eq!(e.key(), Some(spec.key), "{}: {e}", spec.key),
            }
        }
        // Not a number is refused too.
        if !spec.integer {
            assert!(try_value(spec, f64::NAN).is_err(), "{} = nan", spec.key);
        }
    }
    // The special values.
    for text in [
        "[source.simulator]\nrate_hz = 0.0\n",
        "[source.camera]\npacket_size = 0\n",
        "[quality]\nedge_sigmas = 0.0\n",
    ] {
        parse(text).unwrap();
    }
    for (text, key) in [
        ("[solver.search]\nsun_elevations_deg = []\n", "solver.search.sun_elevations_deg"),
        (
            "[solver.search]\nsun_elevations_deg = [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]\n",
            "solver.search.sun_elevations_deg",
        ),
        ("[source.camera]\nroi = [0, 0, 16386, 2]\n", "source.camera.roi"),
        ("[quality]\nedge_sigmas = 1.0\n", "quality.edge_sigmas"),
        ("[quality]\nedge_sigmas = -1.0\n", "quality.edge_sigmas"),
        ("[publish]\nnmea_udp = [\"127.0.0.1:0\"]\n", "publish.nmea_udp[0]"),
    ] {
        let e = parse(text).unwrap_err();
        assert_eq!(e.key(), Some(key), "{text}: {e}");
    }
    // Accepted extremes still convert without panicking where durations are made.
    let max = parse("[inputs]\nmax_age_s = 3600.0\n[publish]\nstale_after_s = 3600.0\n").unwrap();
    let _ = std::time::Duration::from_secs_f64(max.inputs.max_age_s);
    let _ = std::time::Duration::from_secs_f64(max.publish.stale_after_s);
    let _ = std::time::Duration::from_secs_f64(1.0 / crate::daemon_config::MIN_RATE_HZ);
}

#[test]
fn the_ths_mode_is_a_for_the_camera_and_s_for_test_data_unless_configured() {
    for (kind, mode, want) in [
        (SourceKind::Camera, NmeaMode::Auto, ThsMode::Autonomous),
        (SourceKind::Replay, NmeaMode::Auto, ThsMode::Simulator),
        (SourceKind::Simulator, NmeaMode::Auto, ThsMode::Simulator),
        (
            SourceKind::Replay,
            NmeaMode::Autonomous,
            ThsMode::Autonomous,
        ),
        (
            SourceKind::Simulator,
            NmeaMode::Autonomous,
            ThsMode::Autonomous,
        ),
        (SourceKind::Camera, NmeaMode::Simulator, ThsMode::Simulator),
    ] {
        let mut cfg = Config::default();
        cfg.source.kind = kind;
        cfg.publish.nmea_mode = mode;
        let p = cfg.publish_config();
        assert_eq!(p.nmea.mode, want, "{kind:?}, publish.nmea_mode = {mode:?}");
    }
}

/// The parse error of `text`, which must not parse.
fn parse_error(text: &str) -> String {
    match parse(text) {
        Err(e @ ConfigError::Parse { .. }) => e.to_string(),
        other => panic!("{text}: {other:?}"),
    }
}

#[test]
fn addresses_times_formats_and_the_talker_are_read_into_their_types() {
    let cfg = parse(
        "[publish]\nnmea_udp = [\"192.0.2.1:10110\", \"[::1]:10111\"]\nnmea_tcp = \"\"\n\
         json_tcp = \"0.0.0.0:2948\"\nnmea_talker = \"HC\"\n\
         [inputs]\nposition_udp = \"127.0.0.1:5000\"\n\
         [source.simulator]\ntime = \"2026-03-20T12:30:00+01:00\"\n\
         [source.camera]\npixel_format = \"PolarizeMono12p\"\n\
         [sensor]\npixel_format = \"Mono12\"\n",
    )
    .unwrap();
    let addr = |s: &str| s.parse::<SocketAddr>().unwrap();
    assert_eq!(
        cfg.publish.nmea_udp,
        [addr("192.0.2.1:10110"), addr("[::1]:10111")]
    );
    assert_eq!(cfg.publish.nmea_tcp, None);
    assert_eq!(cfg.publish.json_tcp, Some(addr("0.0.0.0:2948")));
    assert_eq!(cfg.publish.http, Some(addr("127.0.0.1:9735")));
    assert_eq!(cfg.publish.nmea_talker, "HC".parse::<Talker>().unwrap());
    assert_eq!(cfg.inputs.position_udp, Some(addr("127.0.0.1:5000")));
    assert_eq!(cfg.inputs.attitude_udp, None);
    assert_eq!(
        cfg.source.simulator.time.to_rfc3339(),
        "2026-03-20T11:30:00+00:00"
    );
    let lucid = cfg.source.camera.pixel_format;
    assert_eq!(
        (lucid.format, lucid.name()),
        (PixelFormat::Mono12p, "PolarizeMono12p")
    );
    assert_eq!(
        cfg.sensor.pixel_format,
        Some(FormatName::from(PixelFormat::Mono12))
    );
    // Written back as the file says them, and read again the same.
    let text = cfg.to_toml_string().unwrap();
    assert!(text.contains("nmea_tcp = \"\"\n"), "{text}");
    assert!(
        text.contains("pixel_format = \"PolarizeMono12p\"\n"),
        "{text}"
    );
    assert_eq!(parse(&text).unwrap(), cfg);
    // The runtime settings are built from the sections.
    let p = cfg.publish_config();
    assert_eq!(p.nmea_udp, cfg.publish.nmea_udp);
    assert_eq!((p.nmea_tcp, p.json_tcp), (None, Some(addr("0.0.0.0:2948"))));
    assert_eq!(p.nmea.talker.as_str(), "HC");
    assert_eq!(p.stale_after, std::time::Duration::from_secs(2));
    // The documented defaults are the sections' defaults.
    let d = Config::default();
    assert_eq!(
        d.source.simulator.time.to_rfc3339(),
        "2026-06-21T09:00:00+00:00"
    );
    assert_eq!(d.publish_config(), crate::publish::PublishConfig::default());
    assert_eq!(
        crate::publish::PublishConfig::default().nmea.mode,
        ThsMode::Autonomous
    );
}

#[test]
fn a_value_that_does_not_parse_is_refused_naming_its_key_and_line() {
    for (text, want) in [
        (
            "[publish]\nstdout = false\nnmea_tcp = \"localhost:10110\"\n",
            "test.toml: line 3, column 12: publish.nmea_tcp = \"localhost:10110\": not an IP \
             address and port (invalid socket address syntax)",
        ),
        (
            "[publish]\nnmea_udp = [\"127.0.0.1:1\", \"127.0.0.1\"]\n",
            "test.toml: line 2, column 12: publish.nmea_udp[1] = \"127.0.0.1\": not an IP \
             address and port (invalid socket address syntax)",
        ),
        (
            "[publish]\nnmea_udp = [\"\"]\n",
            "test.toml: line 2, column 12: publish.nmea_udp[0]: empty address",
        ),
        (
            "[inputs]\nattitude_udp = \"127.0.0.1:99999\"\n",
            "test.toml: line 2, column 16: inputs.attitude_udp = \"127.0.0.1:99999\": not an IP \
             address and port (invalid socket address syntax)",
        ),
        (
            "[source.simulator]\ntime = \"2026-06-21 09:00\"\n",
            "test.toml: line 2, column 8: source.simulator.time = \"2026-06-21 09:00\": not an RFC \
             3339 UTC time",
        ),
        (
            "[publish]\nnmea_talker = \"gp\"\n",
            "test.toml: line 2, column 15: publish.nmea_talker: ",
        ),
        (
            "[sensor]\npixel_format = \"RGB8\"\n",
            "test.toml: line 2, column 16: sensor.pixel_format: ",
        ),
        (
            "[source.camera]\npixel_format = \"PolarizedDolpAolp_Mono8\"\n",
            "test.toml: line 2, column 16: source.camera.pixel_format: ",
        ),
        (
            "[publish]\nhttp = 9735\n",
            "test.toml: line 2, column 8: invalid type: integer `9735`, expected a string",
        ),
    ] {
        let msg = parse_error(text);
        assert!(msg.starts_with(want), "{text}: {msg}");
    }
    // The refusals of pixel formats are pixel.rs's own.
    for (text, name) in [
        ("[sensor]\npixel_format = \"RGB8\"\n", "RGB8"),
        (
            "[source.camera]\npixel_format = \"PolarizedDolpAolp_Mono8\"\n",
            "PolarizedDolpAolp_Mono8",
        ),
    ] {
        let msg = parse_error(text);
        let own = PixelFormat::from_name(name).unwrap_err().to_string();
        assert!(msg.ends_with(&own), "{msg}");
    }
    assert!(
        parse_error("[source.camera]\npixel_format = \"PolarizedDolpAolp_Mono8\"\n")
            .contains("not the raw mosaic")
    );
}
