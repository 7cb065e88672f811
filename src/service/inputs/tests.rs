//! Tests of the live inputs: the rules of applying GGA, RMC and $PASHR, sentence times,
//! interpolation of the live attitude, a real UDP listener, and the refusal of implausible
//! positions and attitudes.

use super::*;

const GGA: &str = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47";
const RMC: &str = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A";

fn with_checksum(body: &str) -> String {
    format!("${body}*{:02X}\r\n", crate::formats::nmea::checksum(body))
}

#[test]
fn apply_rules() {
    let inputs = LiveInputs::new();
    let m = Metrics::new();
    let none = |s: &str, kind| {
        let l = LiveInputs::new();
        let m = Metrics::new();
        assert!(handle_datagram(s.as_bytes(), &l, &m, kind).is_empty());
        l.position_fix().is_none() && l.attitude_fix().is_none()
    };
    // No fix, invalid RMC, PASHR on a position port, PASHR without IMU: nothing.
    assert!(none(
        &with_checksum("GPGGA,123519,4807.038,N,01131.000,E,0,00,,,M,,M,,"),
        InputKind::Both
    ));
    assert!(none(
        &with_checksum("GPRMC,123519,V,4807.038,N,01131.000,E,0,0,230394,,"),
        InputKind::Both
    ));
    let pashr = with_checksum("PASHR,123519.000,90.00,T,1.50,-2.25,0.0,0.1,0.1,0.2,1,1");
    assert!(none(&pashr, InputKind::Position));
    assert!(none(
        &with_checksum("PASHR,123519.000,90.00,T,1.50,-2.25,0.0,0.1,0.1,0.2,1,0"),
        InputKind::Attitude
    ));
    assert!(none(GGA, InputKind::Attitude));

    // RMC first (no altitude yet), then GGA sets it, then RMC keeps it.
    assert!(handle_datagram(RMC.as_bytes(), &inputs, &m, InputKind::Position).is_empty());
    let p = inputs.position_fix().unwrap();
    assert_eq!(p.position.alt, 0.0);
    assert_eq!(
        p.fix_time.unwrap().to_rfc3339(),
        "1994-03-23T12:35:19+00:00"
    );
    handle_datagram(GGA.as_bytes(), &inputs, &m, InputKind::Position);
    assert_eq!(inputs.position_fix().unwrap().position.alt, 545.4);
    // GGA takes its date from the last RMC.
    assert!(inputs.position_fix().unwrap().fix_time.is_some());
    let rmc2 = with_checksum("GNRMC,123520,A,4807.100,N,01131.100,E,0,0,230394,,,A");
    handle_datagram(rmc2.as_bytes(), &inputs, &m, InputKind::Position);
    let p = inputs.position(Duration::from_secs(5)).unwrap();
    assert!((p.lat - 48.11833).abs() < 1e-4 && (p.lon - 11.51833).abs() < 1e-4);
    assert_eq!(p.alt, 545.4);
    assert_eq!(m.position_updates(), 3);
    std::thread::sleep(Duration::from_millis(5));
    assert!(inputs.position(Duration::from_millis(1)).is_none());
}

#[test]
fn sentence_times_take_the_host_date_and_clock() {
    let at = |s: &str| DateTime::parse_from_rfc3339(s).unwrap().with_timezone(&Utc);
    let hms = |h, m, s, ms| NaiveTime::from_hms_milli_opt(h, m, s, ms);
    let received = at("2026-06-21T12:00:00.080Z");
    assert_eq!(
        sentence_time(hms(12, 0, 0, 30), received),
        at("2026-06-21T12:00:00.030Z")
    );
    // Just after midnight, a sentence of the day before.
    assert_eq!(
        sentence_time(hms(23, 59, 59, 990), at("2026-06-22T00:00:00.010Z")),
        at("2026-06-21T23:59:59.990Z")
    );
    // A leap second is clamped to the end of second 59.
    let leap = NaiveTime::from_hms_milli_opt(23, 59, 59, 1_500);
    assert_eq!(
        sentence_time(leap, at("2016-12-31T23:59:59.900Z")).to_rfc3339(),
        "2016-12-31T23:59:59.999999999+00:00"
    );
    // No time, or a clock that disagrees with the host's: the receive time.
    assert_eq!(sentence_time(None, received), received);
    assert_eq!(sentence_time(hms(11, 58, 0, 0), received), received);
}

#[test]
fn live_attitude_is_interpolated_to_the_frame_time_and_waited_for() {
    let inputs = Arc::new(LiveInputs::new());
    let m = Metrics::new();
    let pashr = |t: DateTime<Utc>, heading: f64| {
        with_checksum(&format!(
            "PASHR,{},{heading:.2},T,0.00,4.00,0.0,0.1,0.1,0.2,1,1",
            t.format("%H%M%S%.3f")
        ))
    };
    // Whole milliseconds, as $PASHR gives them.
    let now_ms = || DateTime::from_timestamp_millis(Utc::now().timestamp_millis()).unwrap();
    let frame = now_ms() - chrono::Duration::milliseconds(200);
    // 100 Hz at 40°/s: 0.4° a sample, the frame between two of them.
    for k in 0..5 {
        let t = frame - chrono::Duration::milliseconds(35 - 10 * k);
        handle_datagram(
            pashr(t, 100.0 + 0.4 * k as f64).as_bytes(),
            &inputs,
            &m,
            InputKind::Attitude,
        );
    }
    // Samples at -35, -25, -15, -5, +5 ms: the frame is half way between the last two.
    let a = inputs.attitude_at(frame, None).unwrap();
    assert!((a.heading_deg - 101.4).abs() < 1e-6, "{a:?}");
    assert!((a.pitch_deg - 4.0).abs() < 1e-9);
    // Long after the last sample: none, and no wait for one.
    let t0 = Instant::now();
    let e = inputs
        .attitude_at(frame + chrono::Duration::milliseconds(100), None)
        .unwrap_err();
    assert!(e.detail.contains("no sample after"), "{e}");
    assert!(t0.elapsed() < Duration::from_millis(5));
    // A frame just captured waits for the sample after it.
    let frame = now_ms();
    let feeder = {
        let inputs = inputs.clone();
        let first = pashr(frame - chrono::Duration::milliseconds(4), 200.0);
        let second = pashr(frame + chrono::Duration::milliseconds(6), 201.0);
        std::thread::spawn(move || {
            let m = Metrics::new();
            handle_datagram(first.as_bytes(), &inputs, &m, InputKind::Attitude);
            std::thread::sleep(Duration::from_millis(8));
            handle_datagram(second.as_bytes(), &inputs, &m, InputKind::Attitude);
        })
    };
    std::thread::sleep(Duration::from_millis(2));
    let a = inputs.attitude_at(frame, Some(0.05)).unwrap();
    feeder.join().unwrap();
    assert!((a.heading_deg - 200.4).abs() < 0.002, "{a:?}");
}

/// Waits until `cond` holds (at most 5 s).
async fn until(what: &str, cond: &dyn Fn() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_listener() {
    tokio::time::timeout(Duration::from_secs(10), async {
        let inputs = Arc::new(LiveInputs::new());
        let metrics = Arc::new(Metrics::new());
        let (task, addr) = listen_nmea_udp_addr(
            "127.0.0.1:0".parse().unwrap(),
            inputs.clone(),
            metrics.clone(),
            InputKind::Both,
        )
        .await
        .unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let age = Duration::from_secs(5);

        tx.send_to(GGA.as_bytes(), addr).await.unwrap();
        until("GGA", &|| inputs.position(age).is_some()).await;
        let p = inputs.position(age).unwrap();
        assert!((p.lat - 48.1173).abs() < 1e-9);
        assert!((p.lon - 11.516_666_666_666_667).abs() < 1e-9);
        assert_eq!(p.alt, 545.4);

        // Garbage of all kinds: counted, and the listener carries on.
        let garbage: [&[u8]; 5] = [
            b"\xff\xfe\x00garbage",
            b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*48\r\n",
            b"$PASHR,123519.000,9x.00,T,1.50,-2.25,0.0,0.1,0.1,0.2,1,1*00",
            b"$GPRMC,1235",
            &[b'$'; 3000],
        ];
        for g in garbage {
            tx.send_to(g, addr).await.unwrap();
        }
        until("5 errors", &|| {
            metrics.input_errors(InputSource::Position)
                + metrics.input_errors(InputSource::Attitude)
                == 5
        })
        .await;
        assert_eq!(metrics.input_errors(InputSource::Attitude), 1);

        // Several sentences in one datagram, one of them bad.
        let rmc = with_checksum("GPRMC,123600,A,4807.100,N,01131.100,E,0,0,240394,,");
        let pashr = with_checksum("PASHR,123600.000,271.50,T,+1.50,-2.25,0.0,0.1,0.1,0.2,1,1");
        let dgram = format!("{rmc}$GPGSV,1,1,00*79\r\nnot nmea\r\n{pashr}");
        tx.send_to(dgram.as_bytes(), addr).await.unwrap();
        until("attitude", &|| inputs.attitude(age).is_some()).await;
        until("RMC", &|| metrics.position_updates() == 2).await;
        let (h, pitch, roll) = inputs.attitude(age).unwrap();
        assert_eq!((h, pitch, roll), (271.5, -2.25, 1.5));
        let p = inputs.position(age).unwrap();
        assert!((p.lat - 48.11833).abs() < 1e-4, "{p:?}");
        assert!((p.lon - 11.51833).abs() < 1e-4, "{p:?}");
        assert_eq!(p.alt, 545.4);
        assert_eq!(metrics.attitude_updates(), 1);
        assert_eq!(metrics.input_errors(InputSource::Position), 5);
        task.abort();
        let _ = task.await;
    })
    .await
    .expect("test exceeded its time limit");
}

#[test]
fn bind_error_names_the_input() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let taken = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = taken.local_addr().unwrap();
        let e = listen_nmea_udp(
            addr,
            Arc::new(LiveInputs::new()),
            Arc::new(Metrics::new()),
            InputKind::Position,
        )
        .await
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("NMEA position input {addr}: address in use")
        );
    });
}

fn gga(lat: &str, ns: &str, lon: &str, ew: &str, alt: &str) -> String {
    with_checksum(&format!(
        "GPGGA,123519,{lat},{ns},{lon},{ew},1,08,0.9,{alt},M,46.9,M,,"
    ))
}

#[test]
fn implausible_positions_and_attitudes_are_refused_and_reported() {
    let inputs = LiveInputs::new();
    let m = Metrics::new();
    let age = Duration::from_secs(5);
    let feed = |s: &str| {
        handle_datagram(s.as_bytes(), &inputs, &m, InputKind::Both);
    };
    // An altitude no fix has, though the sentence is well formed.
    feed(&gga(
        "4807.038",
        "N",
        "01131.000",
        "E",
        "10000000000000000.0",
    ));
    assert!(inputs.position_fix().is_none());
    let why = inputs.position_problem(age).unwrap();
    assert!(why.contains("altitude 10000000000000000 m"), "{why}");
    assert_eq!(m.input_errors(InputSource::Position), 1);

    // Munich, then the antipode a moment later: refused, the Munich fix stays.
    feed(&gga("4807.038", "N", "01131.000", "E", "545.4"));
    assert!(inputs.position_problem(age).is_none());
    feed(&gga("4807.038", "S", "16829.000", "W", "0.0"));
    let p = inputs.position_fix().unwrap().position;
    assert!((p.lat - 48.1173).abs() < 1e-3, "{p:?}");
    let why = inputs.position_problem(age).unwrap();
    assert!(why.contains("a jump of 200") && why.contains("km"), "{why}");
    // Munich again: the jump was the error.
    feed(&gga("4807.038", "N", "01131.000", "E", "545.4"));
    assert!(inputs.position_problem(age).is_none());
    // Null Island twice: two fixes that agree overrule the one before them.
    feed(&gga("0000.000", "N", "00000.000", "E", "0.0"));
    assert!(inputs.position_problem(age).is_some());
    feed(&gga("0000.001", "N", "00000.001", "E", "0.0"));
    assert!(inputs.position_problem(age).is_none());
    assert!(inputs.position_fix().unwrap().position.lat.abs() < 1e-3);
    assert_eq!(m.input_errors(InputSource::Position), 3);

    // A roll of 180° (upside down) and a pitch of 70°: refused; a level one clears it.
    feed(&with_checksum(
        "PASHR,123519.000,90.00,T,180.00,0.00,0.0,0.1,0.1,0.2,1,1",
    ));
    let why = inputs.attitude_problem(age).unwrap();
    assert_eq!(why, "roll 180° is beyond ±60°");
    assert!(inputs.attitude_fix().is_none());
    feed(&with_checksum(
        "PASHR,123519.000,90.00,T,1.00,70.00,0.0,0.1,0.1,0.2,1,1",
    ));
    assert!(inputs
        .attitude_problem(age)
        .unwrap()
        .starts_with("pitch 70°"));
    feed(&with_checksum(
        "PASHR,123519.000,90.00,T,1.00,-2.00,0.0,0.1,0.1,0.2,1,1",
    ));
    assert!(inputs.attitude_problem(age).is_none());
    assert_eq!(inputs.attitude(age), Some((90.0, -2.0, 1.0)));
    assert_eq!(m.input_errors(InputSource::Attitude), 2);
}
