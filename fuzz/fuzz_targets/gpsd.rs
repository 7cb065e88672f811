//! gpsd-JSON commands (`?WATCH={…};`, `?POLL;`, `?DEVICES;`, `?VERSION;`, anything else):
//! the TCP client's command splitter, line limit and session, fed the input in pieces as a
//! socket would deliver it (an input starting with a byte of 0x80 or more takes it as a
//! control byte: its low 7 bits plus one are the piece size). Every answer is one JSON object
//! of a known class on one line ending in CRLF, and a client is dropped exactly when it sends
//! a line over the limit.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::metrics::Metrics;
use skycompass::publish::json_out::Conversation;
use skycompass::publish::{Health, MAX_CLIENT_LINE};
use std::sync::Arc;

const CLASSES: [&str; 6] = ["VERSION", "DEVICES", "WATCH", "POLL", "ERROR", "ATT"];

fn check(line: &str) -> serde_json::Value {
    let body = line
        .strip_suffix("\r\n")
        .unwrap_or_else(|| panic!("no CRLF: {line:?}"));
    assert!(!body.contains('\n') && !body.contains('\r'), "{line:?}");
    let v: serde_json::Value = serde_json::from_str(body).expect("a JSON object");
    let class = v["class"].as_str().unwrap_or_default();
    assert!(CLASSES.contains(&class), "{line}");
    v
}

fuzz_target!(|data: &[u8]| {
    let (mut c, greeting) = Conversation::new(Arc::new(Metrics::new()), Arc::new(Health::new()));
    assert_eq!(check(&greeting.expect("a greeting"))["class"], "VERSION");
    let (piece, input) = match data.split_first() {
        Some((&p, rest)) if p >= 0x80 => (usize::from(p & 0x7f) + 1, rest),
        _ => (data.len().max(1), data),
    };
    let mut longest_open = 0usize;
    let mut since_end = 0usize;
    for chunk in input.chunks(piece) {
        for &b in chunk {
            since_end = if matches!(b, b';' | b'\n' | b'\r') {
                0
            } else {
                since_end + 1
            };
            longest_open = longest_open.max(since_end);
        }
        match c.input(chunk) {
            Ok(answers) => {
                for a in &answers {
                    let v = check(a);
                    if v["class"] == "WATCH" {
                        assert!(v["enable"].is_boolean(), "{a}");
                    }
                }
            }
            Err(why) => {
                assert!(longest_open > MAX_CLIENT_LINE, "dropped for {why:?}");
                return;
            }
        }
    }
    assert!(
        longest_open <= MAX_CLIENT_LINE,
        "a {longest_open}-byte line was not refused"
    );
});
