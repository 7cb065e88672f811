//! Interoperability with standard tools: the bundled recording opens in the Python `mcap`
//! reader with rosbags' ROS 2 message decoding, and the published NMEA sentences parse in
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

#[test]
fn the_recording_opens_in_the_python_mcap_and_rosbags_tools() {
    let Some(py) = python() else { return };
    let rec =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning/turning.mcap");
    let out = Command::new(&py)
        .arg(script("check_mcap.py"))
        .arg(&rec)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(v["profile"], "ros2");
    for topic in ["/camera/image_raw", "/camera/metadata", "/ins/imu"] {
        assert_eq!(v["counts"][topic], 20, "{topic}: {v}");
    }
    assert_eq!(v["first_image"]["width"], 612);
    assert_eq!(v["first_image"]["height"], 512);
    assert_eq!(v["first_image"]["encoding"], "mono8");
    assert_eq!(v["schema_text_decoder"], "mcap_ros2");
    // REP 103: the first frame's true heading is 300°, i.e. an ENU yaw of 90° − 300° = 150°.
    let q: Vec<f64> = v["first_imu"]["orientation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let yaw = 2.0 * q[2].atan2(q[3]).to_degrees();
    let heading = skycompass::angles::wrap_360(90.0 - yaw);
    assert!(
        (heading - 300.0).abs() < 1e-9,
        "heading {heading} from {q:?}"
    );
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
