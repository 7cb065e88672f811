use super::*;
use crate::engine::SolveFailure;

fn failed(e: SolveFailure) -> HeadingSolution {
    HeadingSolution::failed_with(e)
}

#[test]
fn failure_log_counts_reasons_most_frequent_first_and_resets_on_a_heading() {
    let mut log = FailureLog::default();
    let residual = || {
        failed(SolveFailure::ResidualTooLarge {
            residual_rms_deg: 20.0,
            limit_deg: 15.0,
        })
    };
    for _ in 0..3 {
        log.note(&residual());
    }
    log.note(&failed(SolveFailure::Decode {
        message: "bad".into(),
    }));
    assert_eq!(log.failed(), 4);
    assert_eq!(log.reasons(), "residual_too_large: 3, decode: 1");
    assert_eq!(log.last_message, "undecodable frame: bad");
    // The first failure warned at once; the next warning waits for the interval.
    let first = log.last_warning.expect("warned");
    log.note(&residual());
    assert_eq!(log.last_warning, Some(first));
    let mut ok = residual();
    ok.error = None;
    ok.heading_deg = Some(12.0);
    log.note(&ok);
    assert_eq!(log.failed(), 0);
    assert_eq!(log.reasons(), "");
    assert!(log.last_warning.is_none());
}

#[test]
fn changed_keys_name_the_leaves() {
    let a = Config::default();
    let mut b = a.clone();
    b.optics.fov_deg = 60.0;
    b.publish.stale_after_s = 3.0;
    assert_eq!(
        changed_keys(&a, &b),
        ["optics.fov_deg", "publish.stale_after_s"]
    );
    assert!(changed_keys(&a, &a).is_empty());
}

/// The causes in `e`'s chain, outermost first.
fn causes(e: &DaemonError) -> Vec<&(dyn std::error::Error + 'static)> {
    std::iter::successors(std::error::Error::source(e), |c| c.source()).collect()
}

#[test]
fn source_and_recording_errors_keep_their_cause() {
    let chain = crate::error_text::chain;
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let mut cfg = Config::default();
    cfg.source.kind = SourceKind::Replay;
    cfg.source.replay.path = Some(missing.clone());
    let e = prepare_source(&cfg).err().expect("refused");
    let io = causes(&e)[0].downcast_ref::<std::io::Error>().expect("io");
    assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
    assert_eq!(
        chain(&e),
        format!(
            "source.replay.path = {}: cannot be opened: {io}",
            missing.display()
        )
    );

    // A file that is not a recording: the reader's error, typed, under the acquisition.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an MCAP file at all").unwrap();
    cfg.source.replay.path = Some(junk.clone());
    let metrics = Arc::new(Metrics::new());
    let e = start_source(prepare_source(&cfg).unwrap(), &cfg, &metrics)
        .err()
        .expect("refused");
    assert!(matches!(e, DaemonError::Acquisition(_)), "{e:?}");
    let recording = causes(&e)
        .into_iter()
        .find_map(|c| c.downcast_ref::<crate::formats::recording::RecordingError>())
        .expect("the recording error in the chain");
    assert!(
        recording.to_string().contains("not an MCAP recording"),
        "{recording}"
    );
    let text = chain(&e);
    assert!(
        text.starts_with("source: acquisition did not start: replay")
            && text.ends_with(&recording.to_string()),
        "{text}"
    );

    let out = dir.path().join("no/such/folder/out.mcap");
    let e = record(Config::default(), &out, Some(1), false, Arc::default()).expect_err("refused");
    assert!(matches!(e, DaemonError::Recording(_)), "{e:?}");
    let io = causes(&e)[0].downcast_ref::<std::io::Error>().expect("io");
    assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
    assert!(chain(&e).contains("out.mcap"), "{}", chain(&e));
}

#[test]
fn status_text_says_waiting_for_camera_until_it_streamed() {
    let cam = SourceKind::Camera;
    assert_eq!(
        status_text(cam, SourceState::Lost, false),
        "waiting for camera"
    );
    assert_eq!(
        status_text(cam, SourceState::Starting, false),
        "waiting for camera"
    );
    assert_eq!(
        status_text(cam, SourceState::Lost, true),
        "camera lost; reconnecting"
    );
    assert_eq!(
        status_text(SourceKind::Replay, SourceState::Streaming, true),
        "replay streaming"
    );
}

#[test]
fn a_looping_replay_is_not_recorded_and_an_existing_file_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.mcap");
    std::fs::write(&out, b"an earlier recording").unwrap();
    let mut cfg = Config::default();
    cfg.source.kind = SourceKind::Replay;
    cfg.source.replay.path = Some(dir.path().join("in.mcap"));
    cfg.source.replay.looping = true;
    let e = record(cfg.clone(), &out, Some(1), false, Arc::default()).expect_err("refused");
    assert!(matches!(e, DaemonError::LoopingReplay), "{e:?}");
    assert!(
        e.to_string().starts_with("source.replay.loop = true:"),
        "{e}"
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"an earlier recording");
    // One pass is recorded (here: refused for its missing input, not for looping).
    cfg.source.replay.looping = false;
    let e = record(cfg, &out, Some(1), false, Arc::default()).expect_err("no input");
    assert!(!matches!(e, DaemonError::LoopingReplay), "{e:?}");
}
