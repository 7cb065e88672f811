//! Tests of the metrics: the rendered text parses back as the Prometheus exposition format, and the
//! metrics are shared across threads.

use super::*;
use std::collections::HashMap;

/// `name{labels}` → value, checking HELP/TYPE lines precede every family.
fn parse_exposition(text: &str) -> HashMap<String, f64> {
    let mut out = HashMap::new();
    let mut typed = std::collections::HashSet::new();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let mut it = rest.split(' ');
            let name = it.next().unwrap();
            let kind = it.next().unwrap();
            assert!(["counter", "gauge", "histogram"].contains(&kind), "{line}");
            assert!(typed.insert(name.to_string()), "duplicate TYPE {name}");
            continue;
        }
        if line.starts_with("# HELP ") {
            continue;
        }
        assert!(!line.starts_with('#') && !line.is_empty(), "{line:?}");
        let (series, value) = line.rsplit_once(' ').unwrap();
        let family = series.split('{').next().unwrap();
        assert!(family.starts_with("skycompass_"), "{family}");
        let base = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| family.strip_suffix(s))
            .filter(|b| typed.contains(*b))
            .unwrap_or(family);
        assert!(typed.contains(base), "no TYPE before {family}");
        let v = match value {
            "NaN" => f64::NAN,
            "+Inf" => f64::INFINITY,
            v => v.parse().unwrap(),
        };
        assert!(out.insert(series.to_string(), v).is_none(), "dup {series}");
    }
    out
}

#[test]
fn render_parses_back() {
    let m = Metrics::new();
    for _ in 0..5 {
        m.inc_frames_in();
    }
    m.inc_frames_dropped();
    m.inc_frames_failed(FailReason::TooFewUnits);
    m.inc_frames_failed(FailReason::TooFewUnits);
    m.inc_frames_failed(FailReason::Decode);
    m.inc_input_errors(InputSource::Attitude);
    m.inc_publish_errors(Sink::TcpJson);
    m.set_heading_deg(123.5);
    m.set_source_state(SourceState::Streaming);
    m.inc_tcp_clients();
    m.inc_tcp_clients();
    m.dec_tcp_clients();
    for s in [0.0001, 0.0007, 0.003, 0.003, 0.3, 7.0, -1.0, f64::NAN] {
        m.observe_stage(Stage::MeasureFit, s);
    }
    m.observe_stage(Stage::Queue, 0.001);

    let text = m.render();
    let v = parse_exposition(&text);
    assert_eq!(v["skycompass_frames_in_total"], 5.0);
    assert_eq!(v["skycompass_frames_dropped_total"], 1.0);
    assert_eq!(
        v["skycompass_frames_failed_total{reason=\"too_few_units\"}"],
        2.0
    );
    assert_eq!(v["skycompass_frames_failed_total{reason=\"decode\"}"], 1.0);
    assert_eq!(
        v["skycompass_frames_failed_total{reason=\"frame_size\"}"],
        0.0
    );
    assert_eq!(v["skycompass_input_errors_total{source=\"attitude\"}"], 1.0);
    assert_eq!(v["skycompass_publish_errors_total{sink=\"tcp_json\"}"], 1.0);
    assert_eq!(v["skycompass_heading_deg"], 123.5);
    assert!(v["skycompass_similarity"].is_nan());
    assert_eq!(v["skycompass_source_up"], 1.0);
    assert_eq!(v["skycompass_source_state{state=\"streaming\"}"], 1.0);
    assert_eq!(v["skycompass_source_state{state=\"lost\"}"], 0.0);
    assert_eq!(v["skycompass_tcp_clients"], 1.0);

    for stage in Stage::ALL {
        let l = stage.label();
        let mut prev = 0.0;
        for le in STAGE_BUCKETS {
            let b = v[&format!("skycompass_stage_seconds_bucket{{stage=\"{l}\",le=\"{le}\"}}")];
            assert!(b >= prev, "{l} not monotonic at {le}");
            prev = b;
        }
        let inf = v[&format!("skycompass_stage_seconds_bucket{{stage=\"{l}\",le=\"+Inf\"}}")];
        assert!(inf >= prev);
        assert_eq!(
            inf,
            v[&format!("skycompass_stage_seconds_count{{stage=\"{l}\"}}")]
        );
    }
    let b = |le: &str| {
        v[&format!("skycompass_stage_seconds_bucket{{stage=\"measure_fit\",le=\"{le}\"}}")]
    };
    // -1 clamps to 0, NaN is ignored: 7 observations, one above 2.5 s.
    assert_eq!(b("0.0005"), 2.0);
    assert_eq!(b("0.001"), 3.0);
    assert_eq!(b("0.005"), 5.0);
    assert_eq!(b("0.5"), 6.0);
    assert_eq!(b("2.5"), 6.0);
    assert_eq!(b("+Inf"), 7.0);
    let sum = v["skycompass_stage_seconds_sum{stage=\"measure_fit\"}"];
    assert!((sum - (0.0001 + 0.0007 + 0.006 + 0.3 + 7.0)).abs() < 1e-12);
    assert_eq!(v["skycompass_stage_seconds_count{stage=\"queue\"}"], 1.0);
    assert_eq!(v["skycompass_stage_seconds_count{stage=\"publish\"}"], 0.0);
}

#[test]
fn metrics_are_shareable() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Metrics>();
}

/// Every failure's metrics label is its `reason` tag in the JSON the publishers write, so that
/// a count in `skycompass_frames_failed_total` and a line of the JSON stream name it alike.
#[test]
fn every_failure_label_is_its_json_reason() {
    let s = || String::from("x");
    let all = [
        SolveFailure::FrameSize {
            width: 1,
            height: 1,
            expected_width: 2,
            expected_height: 2,
        },
        SolveFailure::TooFewUnits {
            used: 1,
            required: 2,
            cause: s(),
        },
        SolveFailure::ResidualTooLarge {
            residual_rms_deg: 9.0,
            limit_deg: 5.0,
        },
        SolveFailure::SunElevation {
            fitted_deg: 1.0,
            expected_deg: 9.0,
            tolerance_deg: 5.0,
        },
        SolveFailure::Geometry {
            lit_fraction: 0.1,
            required: 0.5,
        },
        SolveFailure::Similarity {
            similarity: 0.1,
            required: 0.5,
        },
        SolveFailure::ResidualStructure {
            chi2: 9.0,
            limit: 4.0,
        },
        SolveFailure::SunPosition { message: s() },
        SolveFailure::Decode { message: s() },
        SolveFailure::Attitude { message: s() },
        SolveFailure::Position { detail: s() },
        SolveFailure::Clouds {
            usable_sky_fraction: 0.01,
            required: 0.05,
        },
        SolveFailure::Obstructed {
            usable_sky_fraction: 0.01,
            required: 0.05,
        },
        SolveFailure::SunDisc { detail: s() },
        SolveFailure::Lost {
            frames_since_search: 1,
            interval_frames: 4,
        },
        SolveFailure::Undetermined,
    ];
    let mut labels = Vec::new();
    for f in &all {
        let json = serde_json::to_value(f).expect("a failure serializes");
        let label = FailReason::of(f).label();
        assert_eq!(json["reason"].as_str(), Some(label), "{f:?}");
        labels.push(label);
    }
    // Every engine failure is here once; the reasons the engine does not raise (no frame)
    // are the only labels left.
    labels.sort_unstable();
    labels.dedup();
    assert_eq!(labels.len(), all.len());
    let rest: Vec<_> = FailReason::ALL
        .iter()
        .map(|r| r.label())
        .filter(|l| !labels.contains(l))
        .collect();
    assert_eq!(rest, ["no_frame"]);
}
