//! Interoperability with standard tools: recordings `record` writes and the bundled one open
//! in the Python `mcap` reader with `mcap_ros2` decoding and in rosbags' `AnyReader`, every
//! message of every channel decoded with the values recorded, and the published NMEA
//! sentences parse in
//! pynmea2 with their checksums checked. `scripts/test.sh` provides the Python environment
//! (SKYCOMPASS_PYTHON); without it, outside CI, the checks are skipped with a note.

mod common;

use common::python;

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

fn script(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts/interop")
        .join(name)
        .display()
        .to_string()
}

/// Runs `check_mcap.py` on `rec`: its JSON summary.
fn check_mcap(py: &str, rec: &Path) -> serde_json::Value {
    let out = Command::new(py)
        .arg(script("check_mcap.py"))
        .arg(rec)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON summary")
}

/// `record` of the bundled replay, as fast as it reads, into `dir`.
fn record_the_bundled_replay(dir: &Path) -> std::path::PathBuf {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning");
    let cfg = std::fs::read_to_string(fixture.join("skycompass.toml"))
        .unwrap()
        .replace(
            "path = \"turning.mcap\"",
            &format!(
                "path = {:?}",
                fixture.join("turning.mcap").display().to_string()
            ),
        )
        .replace("speed = \"recorded\"", "speed = \"fast\"");
    let cfg_path = dir.join("skycompass.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let out_path = dir.join("recorded.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .arg("record")
        .arg("--config")
        .arg(&cfg_path)
        .arg("--out")
        .arg(&out_path)
        .output()
        .expect("run skycompass record");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out_path
}

/// Equal to the last bit or two: serde_json's default float parsing can be one ulp off the
/// shortest representation Python prints.
fn assert_close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!(
            (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs()),
            "{what}: {a:?} vs {b:?}"
        );
    }
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn rosbags_and_the_mcap_reader_decode_every_message_record_writes() {
    use skycompass::recording::{RecordedMessage, Recording};
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = record_the_bundled_replay(dir.path());
    let v = check_mcap(&py, &rec);
    assert_eq!(v["profile"], "ros2");
    assert_eq!(v["schema_text_decoder"], "mcap_ros2");
    // rosbags' AnyReader, opened on the file with an empty type store, read every message
    // of every channel, each equal to what mcap_ros2 decoded from the embedded schema text.
    let counts = serde_json::json!({
        "/camera/image_raw": 20, "/camera/metadata": 20, "/ins/imu": 20,
        "/skycompass/heading": 20, "/camera/camera_info": 1
    });
    assert_eq!(v["counts"], counts, "{v}");
    assert_eq!(v["anyreader_counts"], counts, "{v}");
    assert_eq!(
        v["anyreader_types"],
        serde_json::json!({
            "/camera/image_raw": "sensor_msgs/msg/Image",
            "/camera/metadata": "skycompass_msgs/msg/FrameMetadata",
            "/ins/imu": "sensor_msgs/msg/Imu",
            "/skycompass/heading": "skycompass_msgs/msg/HeadingSolution",
            "/camera/camera_info": "sensor_msgs/msg/CameraInfo"
        })
    );
    // The embedded definitions of our own types are the repository's .msg files.
    for name in ["HeadingSolution", "FrameMetadata"] {
        let file = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("msg/skycompass_msgs/msg")
            .join(format!("{name}.msg"));
        let text = std::fs::read_to_string(file).unwrap();
        let schema = v["schemas"][format!("skycompass_msgs/msg/{name}")]
            .as_str()
            .unwrap();
        assert!(
            schema.starts_with(&format!(
                "{text}\n{}\nMSG: std_msgs/Header\n",
                "=".repeat(80)
            )),
            "{name}: {schema}"
        );
    }

    // What skycompass's own reader reads from the same file.
    let (mut frames, mut imus, mut headings) = (Vec::new(), Vec::new(), Vec::new());
    for m in Recording::open(&rec).unwrap().messages() {
        match m.unwrap() {
            RecordedMessage::Frame(f) => frames.push(f),
            RecordedMessage::Imu(i) => imus.push(i),
            RecordedMessage::Heading { value, .. } => headings.push(value),
            _ => {}
        }
    }
    let stamp = |t: chrono::DateTime<chrono::Utc>| t.timestamp_nanos_opt().unwrap();
    // Images: size, encoding and every pixel (CRC-32 of the data).
    let images = v["images"].as_array().unwrap();
    assert_eq!(images.len(), frames.len());
    for (py_img, f) in images.iter().zip(&frames) {
        assert_eq!(py_img["stamp_ns"], stamp(f.time));
        assert_eq!(
            (py_img["width"].as_u64(), py_img["height"].as_u64()),
            (Some(612), Some(512))
        );
        assert_eq!(py_img["encoding"], "mono8");
        assert_eq!(py_img["crc32"], crc32fast::hash(&f.image.data));
    }
    // Metadata: the camera's format and bits of every frame.
    for m in v["metadata"].as_array().unwrap() {
        assert_eq!(
            (m["pixel_format"].as_str(), m["bits"].as_u64()),
            (Some("Mono8"), Some(8))
        );
        assert!(m["exposure_us"].is_null() && m["offset_x"] == -1, "{m}");
    }
    // Attitude: the quaternions as recorded; the first is heading 300°, ENU yaw 150°.
    let imu = v["imu"].as_array().unwrap();
    assert_eq!(imu.len(), imus.len());
    for (py_q, i) in imu.iter().zip(&imus) {
        assert_close(&f64s(&py_q["orientation"]), &i.orientation, "orientation");
    }
    let q = f64s(&imu[0]["orientation"]);
    let heading = skycompass::angles::wrap_360(90.0 - 2.0 * q[2].atan2(q[3]).to_degrees());
    assert!(
        (heading - 300.0).abs() < 1e-9,
        "heading {heading} from {q:?}"
    );
    // The lens: the fixture's equidistant f = 130.43 raw pixels, centre (305.5, 255.5).
    let info = &v["camera_info"][0];
    assert_eq!(info["stamp_ns"], stamp(frames[0].time));
    assert_eq!(info["distortion_model"], "equidistant");
    assert_eq!(f64s(&info["d"]), [0.0; 4]);
    let f = 130.43478260869566;
    assert_close(
        &f64s(&info["k"]),
        &[f, 0.0, 305.5, 0.0, f, 255.5, 0.0, 0.0, 1.0],
        "K",
    );
    assert_eq!(
        (info["width"].as_u64(), info["height"].as_u64()),
        (Some(612), Some(512))
    );
    // Headings: the numbers record solved, as skycompass reads them, near the truth.
    let py_headings = v["headings"].as_array().unwrap();
    assert_eq!(py_headings.len(), headings.len());
    for (h, ours) in py_headings.iter().zip(&headings) {
        for key in [
            "heading_deg",
            "heading_std_deg",
            "similarity",
            "residual_rms_deg",
        ] {
            let (a, b) = (h[key].as_f64(), ours[key].as_f64());
            assert!(a.is_some() && b.is_some(), "{key}: {h} vs {ours}");
            assert_close(&[a.unwrap_or(0.0)], &[b.unwrap_or(f64::NAN)], key);
        }
        assert_eq!(h["valid"], true, "{h}");
        assert_eq!(h["error_reason"], "");
        assert!(h["heading_std_deg"].as_f64().unwrap() < 0.2, "{h}");
    }
    let truth = [300.0, 304.0, 308.0, 312.0];
    for (h, t) in py_headings.iter().zip(truth) {
        let got = h["heading_deg"].as_f64().unwrap();
        assert!(
            skycompass::angles::heading_diff_deg(got, t).abs() < 0.2,
            "{got} vs {t}"
        );
    }
}

#[test]
fn the_bundled_recording_opens_in_the_python_mcap_and_rosbags_tools() {
    let Some(py) = python() else { return };
    let rec =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning/turning.mcap");
    let v = check_mcap(&py, &rec);
    assert_eq!(v["profile"], "ros2");
    for topic in [
        "/camera/image_raw",
        "/camera/metadata",
        "/ins/imu",
        "/skycompass/heading",
    ] {
        assert_eq!(v["counts"][topic], 20, "{topic}: {v}");
        assert_eq!(v["anyreader_counts"][topic], 20, "{topic}: {v}");
    }
    assert_eq!(v["counts"]["/camera/camera_info"], 1);
    assert_eq!(v["first_image"]["width"], 612);
    assert_eq!(v["first_image"]["height"], 512);
    assert_eq!(v["first_image"]["encoding"], "mono8");
    // The quick start's figures: the first headings against the truth of 300°, 304°, ….
    let headings: Vec<String> = v["headings"]
        .as_array()
        .unwrap()
        .iter()
        .take(4)
        .map(|h| format!("{:.2}", h["heading_deg"].as_f64().unwrap()))
        .collect();
    assert_eq!(headings, ["299.86", "303.92", "307.92", "311.96"]);
}

#[test]
fn published_nmea_parses_in_pynmea2() {
    let Some(py) = python() else { return };
    let headings = [0.0, 0.004, 45.5, 123.456, 359.994, 271.25];
    let mut text = String::new();
    let t = skycompass::nmea::Talker::DEFAULT;
    let a = skycompass::nmea::ThsMode::Autonomous;
    for h in headings {
        text.push_str(&skycompass::nmea::ths(t, Some(h), true, a));
        text.push_str(&skycompass::nmea::hdt(t, h));
    }
    text.push_str(&skycompass::nmea::ths(t, None, false, a));
    let mut child = Command::new(&py)
        .arg(script("check_nmea.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run python");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let parsed = common::json_lines(&out);
    assert_eq!(parsed.len(), 2 * headings.len() + 1);
    for (i, h) in headings.iter().enumerate() {
        let (ths, hdt) = (&parsed[2 * i], &parsed[2 * i + 1]);
        assert_eq!(ths["type"], "THS");
        assert_eq!(ths["status"], "A");
        assert_eq!(hdt["type"], "HDT");
        for p in [ths, hdt] {
            assert_eq!(p["talker"], "IN");
            let got = p["heading"].as_f64().unwrap();
            assert!(
                skycompass::angles::heading_diff_deg(got, *h).abs() <= 0.005,
                "{p} vs {h}"
            );
        }
    }
    let last = parsed.last().unwrap();
    assert_eq!(last["status"], "V");
    assert!(last["heading"].is_null());
}

#[test]
fn numpy_loads_the_npy_files_the_project_writes_with_the_values_written() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    // Shapes whose order shows (3 × 22 is not 22 × 3), a long first axis (the header keeps
    // room for it to grow, as numpy's does), 1-D, 3-D and empty arrays; values that name their
    // index, and the awkward ones: −0.0, a subnormal, the extremes, infinities and a NaN.
    let indexed = |shape: &[usize]| -> Vec<f64> {
        let n: usize = shape.iter().product();
        (0..n).map(|i| i as f64 * 1.5 - 7.25).collect()
    };
    let mut special = indexed(&[3, 22]);
    special[..8].copy_from_slice(&[
        -0.0,
        5e-324,
        f64::MAX,
        f64::MIN_POSITIVE,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        std::f64::consts::PI,
    ]);
    let arrays: Vec<(&str, Vec<usize>, Vec<f64>)> = vec![
        ("special.npy", vec![3, 22], special),
        ("long.npy", vec![123_457, 2], indexed(&[123_457, 2])),
        ("flat.npy", vec![5], indexed(&[5])),
        ("cube.npy", vec![2, 3, 4], indexed(&[2, 3, 4])),
        ("empty.npy", vec![0, 22], Vec::new()),
    ];
    let mut files = Vec::new();
    for (name, shape, values) in &arrays {
        let path = dir.path().join(name);
        skycompass::npy::write_f64_file(&path, shape, values).unwrap();
        files.push(path);
    }
    // A calibration, saved the way `calibrate` and `simulate` save theirs.
    let mut cal = skycompass::calibration::Calibration::default();
    for (i, key) in [(3u32, 1001u32), (0, 0), (1023, 7)].into_iter().enumerate() {
        let mut e = skycompass::calibration::UnitErrors::default();
        e.lambda[i] = 1.0 + 0.01 * (i as f64 + 1.0);
        e.alpha[3] += 0.001 * i as f64;
        cal.units.insert(key, e);
    }
    let cal_path = dir.path().join("calibration.npy");
    cal.save(&cal_path).unwrap();
    let mut rows: Vec<_> = cal.units.iter().collect();
    rows.sort_by_key(|(k, _)| **k);
    let cal_values: Vec<f64> = rows
        .iter()
        .flat_map(|((r, c), e)| {
            [f64::from(*r), f64::from(*c)]
                .into_iter()
                .chain(e.to_array())
        })
        .collect();
    files.push(cal_path);

    let refs: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let views = common::numpy_reads(&py, &refs);
    for ((_, shape, values), view) in arrays.iter().zip(&views) {
        common::assert_numpy_read(view, shape, values);
    }
    common::assert_numpy_read(&views[arrays.len()], &[3, 22], &cal_values);
    assert_eq!(cal_values[..2], [0.0, 0.0], "rows sorted by (row, col)");
}
