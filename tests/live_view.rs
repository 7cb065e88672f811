//! The live view in a real browser: Debian's headless Chromium loads the status page from the
//! daemon replaying the bundled recording, and the page shows the heading the daemon's gpsd
//! JSON output published for the same frame, with the AOP, DOP and residual images decoded.
//! Screenshots at a phone's width and a desktop's are kept under `target/tmp/live-view/`.
//! While nobody watches, the processing thread captures nothing and the renderer renders
//! nothing (`skycompass_live_captures_total`, `skycompass_live_renders_total`).

mod daemon_support;

use daemon_support::*;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where the screenshots are kept.
fn artefacts() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("live-view");
    std::fs::create_dir_all(&dir).expect("artefact dir");
    dir
}

/// Runs headless Chromium on `url` with `extra` arguments and a fresh profile; its stdout.
/// Killed after 90 s.
fn chromium(url: &str, extra: &[String]) -> String {
    let profile = tempfile::tempdir().expect("profile dir");
    let mut child = Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(extra)
        .arg(url)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromium (Debian package chromium; scripts/install-deps.sh installs it)");
    let mut out = child.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        if child.try_wait().expect("wait chromium").is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish within 90 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    reader.join().expect("chromium output")
}

/// `GET path`: the status and the body's bytes.
fn get_bytes(addr: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )
    .expect("write");
    let mut all = Vec::new();
    let _ = s.read_to_end(&mut all);
    let split = all
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("response head");
    let head = String::from_utf8_lossy(&all[..split]).to_string();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, all[split + 4..].to_vec())
}

fn metrics(http: SocketAddr) -> String {
    let (code, body) = http_get(http, "/metrics");
    assert_eq!(code, 200);
    body
}

/// The value of attribute `name` in the first tag of `dom` that has `id="ID"`.
fn attr(dom: &str, id: &str, name: &str) -> Option<String> {
    let start = dom.find(&format!("id=\"{id}\""))?;
    let tag_start = dom[..start].rfind('<')?;
    let tag = &dom[tag_start..tag_start + dom[tag_start..].find('>')?];
    let key = format!("{name}=\"");
    let at = tag.find(&key)? + key.len();
    Some(tag[at..at + tag[at..].find('"')?].to_string())
}

/// The text inside the element with `id="ID"` (up to its first child or end tag).
fn text_of(dom: &str, id: &str) -> Option<String> {
    let start = dom.find(&format!("id=\"{id}\""))?;
    let open_end = start + dom[start..].find('>')? + 1;
    let close = open_end + dom[open_end..].find('<')?;
    Some(dom[open_end..close].to_string())
}

#[test]
fn the_status_page_in_chromium_shows_the_published_heading_and_the_images() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = fixture_config(None, 4.0);
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();

    // The daemon's JSON output (gpsd protocol), every ATT object of the run.
    let atts: Arc<Mutex<Vec<serde_json::Value>>> = Arc::default();
    let mut json = TcpStream::connect(json_tcp).expect("connect json");
    json.write_all(b"?WATCH={\"enable\":true,\"json\":true};\n")
        .expect("?WATCH");
    json.set_read_timeout(Some(Duration::from_secs(60)))
        .expect("timeout");
    let sink = atts.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(json).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                if v["class"] == "ATT" {
                    sink.lock().unwrap().push(v);
                }
            }
        }
    });

    // Nobody watching: frames are solved and published, nothing is captured or rendered.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let m = metrics(http);
        if metric(&m, "skycompass_frames_solved_total").unwrap_or(0.0) >= 10.0 {
            assert_eq!(
                metric(&m, "skycompass_live_captures_total"),
                Some(0.0),
                "{m}"
            );
            assert_eq!(
                metric(&m, "skycompass_live_renders_total"),
                Some(0.0),
                "{m}"
            );
            break;
        }
        assert!(Instant::now() < deadline, "no frames solved: {m}");
        std::thread::sleep(Duration::from_millis(100));
    }
    // /metrics and /health are not viewers either.
    let _ = http_get(http, "/health");
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(
        metric(&metrics(http), "skycompass_live_captures_total"),
        Some(0.0)
    );

    // The page is one self-contained document: nothing is fetched from elsewhere.
    let (code, page) = http_get(http, "/");
    assert_eq!(code, 200);
    assert!(page.contains("<svg id=\"rose\""), "{page}");
    for outside in ["src=\"http", "href=\"http", "@import", "url(", "<link"] {
        assert!(
            !page.contains(outside),
            "the page refers outside: {outside}"
        );
    }

    // A first viewer: images within a few frames.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let (code, _) = get_bytes(http, "/live/aop.png");
        if code == 200 {
            break;
        }
        assert_eq!(code, 503);
        assert!(Instant::now() < deadline, "no image after 10 s");
        std::thread::sleep(Duration::from_millis(100));
    }

    let url = format!("http://{http}/");
    let out = artefacts();
    let dom = chromium(
        &url,
        &["--virtual-time-budget=5000".into(), "--dump-dom".into()],
    );
    let frame: u64 = attr(&dom, "heading", "data-frame")
        .and_then(|f| f.parse().ok())
        .unwrap_or_else(|| panic!("no frame on the page: {dom}"));
    let shown: f64 = attr(&dom, "heading", "data-value")
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no heading on the page: {dom}"));
    let text = text_of(&dom, "heading").unwrap_or_default();
    assert_eq!(text, format!("{shown:.1}°"), "{dom}");
    assert_eq!(attr(&dom, "status", "class").as_deref(), Some("pill valid"));
    // Each image decoded by the browser, at its full size.
    for id in ["aop", "dop", "residual"] {
        assert_eq!(
            attr(&dom, id, "data-loaded").as_deref(),
            Some("1"),
            "{id}: {dom}"
        );
        let w: u32 = attr(&dom, id, "data-w")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        let h: u32 = attr(&dom, id, "data-h")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        assert!(w >= 100 && h >= 100, "{id} is {w}×{h}");
    }
    // The page's frame and heading are the daemon's JSON output for that frame.
    let deadline = Instant::now() + Duration::from_secs(5);
    let published = loop {
        let found = atts
            .lock()
            .unwrap()
            .iter()
            .find(|a| a["frame"].as_u64() == Some(frame))
            .cloned();
        if let Some(a) = found {
            break a;
        }
        assert!(Instant::now() < deadline, "frame {frame} never published");
        std::thread::sleep(Duration::from_millis(50));
    };
    let want = published["heading"].as_f64().expect("published heading");
    assert!(
        (shown - want).abs() < 1e-9,
        "frame {frame}: the page shows {shown}, the daemon published {want}"
    );
    println!("frame {frame}: page {text}, JSON {want}");

    // The images the page loads decode, and show a sky: many colours, none of them dominant
    // outside the background.
    for name in ["aop", "dop", "residual"] {
        let (code, png) = get_bytes(http, &format!("/live/{name}.png"));
        assert_eq!(code, 200, "{name}");
        let img = image::load_from_memory_with_format(&png, image::ImageFormat::Png)
            .unwrap_or_else(|e| panic!("{name}.png: {e}"))
            .to_rgb8();
        let colours: std::collections::HashSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        assert!(
            colours.len() > 50,
            "{name}.png has {} colours",
            colours.len()
        );
    }
    // The raw mosaic on request: the frame's size, 8 bits.
    let deadline = Instant::now() + Duration::from_secs(10);
    let raw = loop {
        let (code, png) = get_bytes(http, "/live/raw.png");
        if code == 200 {
            break image::load_from_memory(&png).expect("raw.png decodes");
        }
        assert!(Instant::now() < deadline, "no raw mosaic after 10 s");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(
        (raw.width(), raw.height()),
        (cfg.sensor.width, cfg.sensor.height)
    );

    // Screenshots: a phone (412×915, and the whole page at that width) and a desktop.
    for (name, size) in [
        ("phone.png", "412,915"),
        ("phone_full.png", "412,1900"),
        ("desktop.png", "1280,1000"),
    ] {
        let shot = out.join(name);
        let _ = std::fs::remove_file(&shot);
        chromium(
            &url,
            &[
                "--virtual-time-budget=5000".into(),
                format!("--window-size={size}"),
                format!("--screenshot={}", shot.display()),
            ],
        );
        let img = image::open(&shot).unwrap_or_else(|e| panic!("{}: {e}", shot.display()));
        let (w, h) = size
            .split_once(',')
            .map(|(w, h)| (w.parse::<u32>().unwrap(), h.parse::<u32>().unwrap()))
            .unwrap();
        assert_eq!((img.width(), img.height()), (w, h), "{name}");
        println!("screenshot {}", shot.display());
    }

    // Viewers gone: within the wanted time the captures stop.
    let m = metrics(http);
    let renders = metric(&m, "skycompass_live_renders_total").unwrap_or(0.0);
    assert!(renders >= 3.0, "{m}");
    std::thread::sleep(Duration::from_secs(4));
    let before = metric(&metrics(http), "skycompass_live_captures_total").unwrap_or(-1.0);
    std::thread::sleep(Duration::from_secs(2));
    let m = metrics(http);
    assert_eq!(
        metric(&m, "skycompass_live_captures_total"),
        Some(before),
        "captures went on without a viewer"
    );
    assert!(metric(&m, "skycompass_frames_solved_total").unwrap_or(0.0) > 30.0);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
}

/// The Foxglove WebSocket listener, read by a client written from the protocol's
/// specification (`scripts/interop/foxglove_client.py`, the `websockets` package): the
/// advertised channels, a heading that is the daemon's gpsd JSON output for its frame, the AOP
/// image and the raw mosaic decoded to their pixels; and nothing captured before the client
/// subscribed.
#[cfg(feature = "foxglove")]
#[test]
fn a_foxglove_websocket_client_sees_the_channels_and_decodes_a_heading_and_images() {
    let Some(python) = std::env::var("SKYCOMPASS_PYTHON")
        .ok()
        .filter(|p| !p.is_empty())
    else {
        assert!(
            std::env::var_os("CI").is_none(),
            "SKYCOMPASS_PYTHON is not set: run the tests through scripts/test.sh"
        );
        eprintln!("skipped: SKYCOMPASS_PYTHON not set (scripts/test.sh sets it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 4.0);
    cfg.publish.foxglove.enabled = true;
    cfg.publish.foxglove.address = ([127, 0, 0, 1], 0).into();
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let fox: SocketAddr = field(
        &d.wait_log("publishing", Duration::from_secs(5)),
        "foxglove",
    )
    .parse()
    .expect("foxglove address in the log");
    assert!(fox.ip().is_loopback() && fox.port() != 0, "{fox}");
    let json = TcpStream::connect(json_tcp).expect("connect json");
    let atts =
        std::thread::spawn(move || read_json_lines(json, "ATT", 1000, Duration::from_secs(25)));

    // Frames flow; with the client connected but not yet subscribed, nothing is captured.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(
        metric(&metrics(http), "skycompass_live_captures_total"),
        Some(0.0)
    );

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/foxglove_client.py");
    let run = |offered: &str| {
        let out = Command::new(&python)
            .arg(&script)
            .arg(format!("ws://{fox}"))
            .arg("15")
            .args([
                "/skycompass/heading",
                "/skycompass/aop",
                "/skycompass/raw_mosaic",
            ])
            .env("FOXGLOVE_SUBPROTOCOLS", offered)
            .output()
            .expect("run the Foxglove client");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout)
            .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
    };
    // The foxglove crate's server names the protocol foxglove.sdk.v1 and refuses the older
    // name alone.
    let refused = run("foxglove.websocket.v1");
    assert_eq!(refused["refused"], 400, "{refused}");
    let r = run("foxglove.websocket.v1,foxglove.sdk.v1");
    assert_eq!(r["subprotocol"], "foxglove.sdk.v1", "{r}");
    assert_eq!(r["server"], "skycompass");
    let channels: Vec<(String, String, String)> = r["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap_or("").to_string(),
                c["encoding"].as_str().unwrap_or("").to_string(),
                c["schemaName"].as_str().unwrap_or("").to_string(),
            )
        })
        .collect();
    for (topic, encoding, schema) in [
        ("/skycompass/heading", "json", "skycompass.Heading"),
        ("/skycompass/aop", "protobuf", "foxglove.CompressedImage"),
        ("/skycompass/dop", "protobuf", "foxglove.CompressedImage"),
        (
            "/skycompass/residual",
            "protobuf",
            "foxglove.CompressedImage",
        ),
        (
            "/skycompass/raw_mosaic",
            "protobuf",
            "foxglove.CompressedImage",
        ),
    ] {
        assert!(
            channels.contains(&(topic.into(), encoding.into(), schema.into())),
            "{topic} not advertised: {channels:?}"
        );
    }
    let msgs = &r["messages"];
    let heading = msgs["/skycompass/heading"]
        .as_array()
        .and_then(|m| m.iter().rev().find(|m| m["json"]["status"] == "valid"))
        .unwrap_or_else(|| panic!("no valid heading: {r}"))["json"]
        .clone();
    let aop = &msgs["/skycompass/aop"][0];
    assert_eq!(aop["format"], "png", "{r}");
    assert_eq!(aop["image"]["width"], 360, "{aop}");
    assert!(
        aop["image"]["distinct_bytes"].as_u64().unwrap_or(0) > 50,
        "{aop}"
    );
    let raw = &msgs["/skycompass/raw_mosaic"][0];
    assert_eq!(raw["image"]["width"], cfg.sensor.width, "{raw}");
    assert_eq!(raw["image"]["height"], cfg.sensor.height, "{raw}");
    assert_eq!(raw["image"]["colour_type"], 0, "{raw}");

    // The heading is the one the gpsd JSON output published for that frame.
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
    let atts = atts.join().expect("ATT reader");
    let frame = heading["frame"].as_u64().expect("frame");
    let published = atts
        .iter()
        .find(|a| a["frame"].as_u64() == Some(frame))
        .unwrap_or_else(|| panic!("frame {frame} not in the JSON output"));
    assert_eq!(published["heading"], heading["heading"], "frame {frame}");
    println!("Foxglove: frame {frame}, heading {}", heading["heading"]);
}
