//! Tests of the NMEA sentences: GGA, RMC and $PASHR parsed from known examples, the sentences
//! written, checksums, and errors naming sentence and field; random input never panics.

use super::*;

const GGA: &str = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47";
const RMC: &str = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A";

fn with_checksum(body: &str) -> String {
    format!("${body}*{:02X}", checksum(body))
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-9, "{a} vs {b}");
}

#[test]
fn classic_gga() {
    let Sentence::Gga {
        time,
        lat,
        lon,
        alt_m,
        quality,
        satellites,
    } = parse(GGA).unwrap()
    else {
        panic!("not GGA")
    };
    assert_eq!(time, NaiveTime::from_hms_opt(12, 35, 19));
    close(lat.unwrap(), 48.0 + 7.038 / 60.0);
    close(lon.unwrap(), 11.0 + 31.0 / 60.0);
    close(alt_m.unwrap(), 545.4);
    assert_eq!(quality, 1);
    assert_eq!(satellites, Some(8));
}

#[test]
fn classic_rmc() {
    let Sentence::Rmc {
        time,
        date,
        valid,
        lat,
        lon,
    } = parse(&format!("  {RMC}\r\n")).unwrap()
    else {
        panic!("not RMC")
    };
    assert_eq!(time, NaiveTime::from_hms_opt(12, 35, 19));
    assert_eq!(date, NaiveDate::from_ymd_opt(1994, 3, 23));
    assert!(valid);
    close(lat.unwrap(), 48.1173);
    close(lon.unwrap(), 11.0 + 31.0 / 60.0);
}

#[test]
fn southern_western_and_other_talkers() {
    let s = with_checksum("GNRMC,000000.50,A,3351.000,S,15112.600,W,0,0,010125,,,A");
    let Sentence::Rmc { lat, lon, time, .. } = parse(&s).unwrap() else {
        panic!()
    };
    close(lat.unwrap(), -(33.0 + 51.0 / 60.0));
    close(lon.unwrap(), -(151.0 + 12.6 / 60.0));
    assert_eq!(time, NaiveTime::from_hms_milli_opt(0, 0, 0, 500));
    // Mode N: not valid even with status A.
    let s = with_checksum("GARMC,000000,A,3351.000,S,15112.600,W,0,0,010125,,,N");
    assert!(matches!(
        parse(&s).unwrap(),
        Sentence::Rmc { valid: false, .. }
    ));
    let s = with_checksum("INHDT,274.07,T");
    assert_eq!(
        parse(&s).unwrap(),
        Sentence::Hdt {
            heading_deg: 274.07
        }
    );
    assert_eq!(
        parse("$GPGSV,1,1,00*79").unwrap(),
        Sentence::Other("GPGSV".into())
    );
}

#[test]
fn pashr_novatel_example() {
    // NovAtel OEM7 documentation example.
    let s = "$PASHR,163029.000,158.09,T,-0.30,+0.31,+0.01,0.029,0.029,0.059,1,1*3B";
    assert_eq!(
        parse(s).unwrap(),
        Sentence::Pashr {
            time: NaiveTime::from_hms_opt(16, 30, 29),
            heading_deg: 158.09,
            roll_deg: -0.30,
            pitch_deg: 0.31,
            heading_true: true,
            gnss_quality: Some(1),
            imu_status: Some(1),
        }
    );
    // Ten fields (older firmware without the IMU flag).
    let s = with_checksum("PASHR,010203.5,10.5,T,1.0,-2.0,0.0,0.1,0.1,0.2,2");
    assert!(matches!(
        parse(&s).unwrap(),
        Sentence::Pashr {
            imu_status: None,
            ..
        }
    ));
    // The Ashtech ATT form is another sentence.
    let s = with_checksum("PASHR,ATT,88536.0000,345.9640,0.0390,-0.9052,0.0024,0.0144,0");
    assert_eq!(parse(&s).unwrap(), Sentence::Other("PASHR,ATT".into()));
}

#[test]
fn output_sentences() {
    let he: Talker = "HE".parse().unwrap();
    let a = ThsMode::Autonomous;
    assert_eq!(hdt(he, 123.454), "$HEHDT,123.45,T*1E\r\n");
    assert_eq!(ths(he, Some(123.45), true, a), "$HETHS,123.45,A*1C\r\n");
    assert_eq!(ths(he, None, false, a), "$HETHS,,V*14\r\n");
    assert_eq!(ths(he, Some(10.0), false, a), "$HETHS,10.00,V*3B\r\n");
    // Checksums computed independently (Python) for the default talker and the simulator mode.
    let t = Talker::DEFAULT;
    assert_eq!(hdt(t, 123.454), "$INHDT,123.45,T*14\r\n");
    let sim = ThsMode::Simulator;
    assert_eq!(ths(t, Some(123.45), true, sim), "$INTHS,123.45,S*04\r\n");
    assert_eq!(ths(t, Some(123.45), false, sim), "$INTHS,123.45,V*01\r\n");
    for bad in ["", "H", "he", "HEX", "H-", "ÄB"] {
        assert!(bad.parse::<Talker>().is_err(), "{bad}");
    }
    // Wrapping and rounding stay in [0, 360).
    assert!(hdt(t, 359.999).starts_with("$INHDT,0.00,T*"));
    assert!(hdt(t, -90.0).starts_with("$INHDT,270.00,T*"));
    assert!(hdt(t, f64::NAN).starts_with("$INHDT,,T*"));
    assert!(ths(t, Some(f64::INFINITY), true, a).starts_with("$INTHS,,V*"));
    // Our output parses back with its checksum.
    for h in [0.0, 0.004, 45.5, 180.0, 359.99] {
        let Sentence::Hdt { heading_deg } = parse(&hdt(t, h)).unwrap() else {
            panic!()
        };
        close(heading_deg, (h * 100.0f64).round() / 100.0);
        assert!(matches!(
            parse(&ths(t, Some(h), true, a)).unwrap(),
            Sentence::Other(x) if x == "INTHS"
        ));
    }
}

#[test]
fn checksum_rules() {
    let bad = GGA.replace("*47", "*48");
    assert!(matches!(
        parse(&bad),
        Err(NmeaError::ChecksumMismatch {
            given: 0x48,
            computed: 0x47,
            ..
        })
    ));
    let lower = GGA.replace("*47", "*4z");
    assert!(matches!(
        parse(&lower),
        Err(NmeaError::BadChecksumField { .. })
    ));
    let none = GGA.trim_end_matches("*47");
    assert!(matches!(
        parse(none),
        Err(NmeaError::MissingChecksum { .. })
    ));
    let lax = ParseOptions {
        require_checksum: false,
        ..Default::default()
    };
    assert!(matches!(
        parse_with(none, &lax).unwrap(),
        Sentence::Gga { .. }
    ));
    // Lowercase hex is accepted.
    assert!(parse("$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6a").is_ok());
}

#[test]
fn field_errors_name_sentence_and_field() {
    let s = with_checksum("GPGGA,123519,48x7.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
    let e = parse(&s).unwrap_err();
    assert_eq!(
        e.to_string(),
        "GGA field 2 (latitude) '48x7.038': not a number"
    );
    let s = with_checksum("GPGGA,123519,4807.038,Q,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
    assert!(parse(&s).unwrap_err().to_string().contains("field 3 (N/S)"));
    let s = with_checksum("GPGGA,126019,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
    assert!(parse(&s).unwrap_err().to_string().contains("(time)"));
    let s = with_checksum("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,320394,003.1,W");
    assert!(parse(&s)
        .unwrap_err()
        .to_string()
        .contains("RMC field 9 (date)"));
    let s = with_checksum("HEHDT,361.0,T");
    assert!(parse(&s)
        .unwrap_err()
        .to_string()
        .contains("HDT field 1 (heading)"));
    let s = with_checksum("HEHDT,nan,T");
    assert!(parse(&s).unwrap_err().to_string().contains("not a number"));
    let s = with_checksum("GPGGA,123519,4867.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
    assert!(parse(&s).unwrap_err().to_string().contains("out of range"));
}

#[test]
fn truncated_empty_garbage_overlong() {
    let s = with_checksum("GPGGA,123519,4807.038,N");
    assert_eq!(
        parse(&s).unwrap_err(),
        NmeaError::TooFewFields {
            sentence: "GGA",
            got: 3,
            expected: 14
        }
    );
    assert!(matches!(
        parse(&GGA[..30]),
        Err(NmeaError::MissingChecksum { .. })
    ));
    assert_eq!(parse(""), Err(NmeaError::Empty));
    assert_eq!(parse(" \r\n"), Err(NmeaError::Empty));
    assert_eq!(parse("GPGGA,1*00"), Err(NmeaError::NoStart));
    assert_eq!(parse("$GP\u{e9}GA*00"), Err(NmeaError::NotAscii));
    assert_eq!(parse("$\x01\x02*03"), Err(NmeaError::NotAscii));
    assert!(matches!(parse("$*00"), Err(NmeaError::BadAddress(_))));
    assert!(matches!(
        parse(&with_checksum("gpgga,")),
        Err(NmeaError::BadAddress(_))
    ));
    assert!(matches!(
        parse(&with_checksum("G1GGA,1")),
        Err(NmeaError::BadAddress(_))
    ));
    let long = with_checksum(&format!("GPTXT,{}", "A".repeat(200)));
    assert!(matches!(parse(&long), Err(NmeaError::TooLong { .. })));
    let strict = ParseOptions {
        max_len: NMEA_MAX_LEN - 2,
        ..Default::default()
    };
    let s = with_checksum(
        "GNGGA,123519.00,4807.0380000,N,01131.0000000,E,4,12,0.9,545.412,M,46.912,M,1.0,0000",
    );
    assert!(matches!(
        parse_with(&s, &strict),
        Err(NmeaError::TooLong { .. })
    ));
    assert!(parse(&s).is_ok());
}

#[test]
fn random_inputs_never_panic() {
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = || {
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (x >> 33) as u32
    };
    let alphabet = b"$*,.-+0123456789ABCDEFGNPRSTVWHMa \r\n";
    let mut ok = 0;
    for round in 0..5000 {
        let len = (next() % 100) as usize;
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                let r = next();
                if round % 2 == 0 {
                    (r & 0xff) as u8
                } else {
                    alphabet[(r as usize) % alphabet.len()]
                }
            })
            .collect();
        let text = String::from_utf8_lossy(&bytes);
        let _ = parse(&text);
        // Mutate a real sentence too, re-checksummed so the field parsers run.
        let mut body: Vec<u8> = RMC[1..RMC.len() - 3].bytes().collect();
        for _ in 0..3 {
            let k = (next() as usize) % body.len();
            body[k] = alphabet[(next() as usize) % (alphabet.len() - 3)];
        }
        let body = String::from_utf8_lossy(&body).replace('*', "");
        if parse_with(
            &with_checksum(&body),
            &ParseOptions {
                require_checksum: false,
                ..Default::default()
            },
        )
        .is_ok()
        {
            ok += 1;
        }
    }
    assert!(ok > 0);
}
