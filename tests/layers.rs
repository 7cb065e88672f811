//! The layering rule of the source tree: the numerical core imports no async runtime, no
//! network stack and nothing of the service side.
//!
//! The core is what turns pixels into a heading — `pixel`, `stokes`, `calibration` (the model
//! and its offline fit), `optics`, `measure`, `parallel` (its helper thread), `sensor`, `sky`,
//! `solver`, `engine`, the conventions of `geometry` and the simulator `sim`. It may use
//! `formats` (the calibration is a `.npy` file) and its own modules, but not `service`,
//! `publish`, `source`, `cli`, the configuration file's types (`config`, which builds the
//! publishers' settings), tokio, axum, hyper or `std::net`. A violation would let a change of
//! the daemon reach the fit, and would make the core impossible to use without a runtime.
//!
//! The check reads the source files (comments excluded) rather than the compiled crate, so it
//! also catches a path written out in full inside a function body.

use std::path::{Path, PathBuf};

/// The files and folders of `src/` that form the numerical core.
const CORE: &[&str] = &[
    "pixel.rs",
    "stokes.rs",
    "calibration",
    "optics",
    "measure",
    "parallel.rs",
    "sensor.rs",
    "sky",
    "solver",
    "engine.rs",
    "geometry",
    "sim",
];

/// External crates the core must not name.
const FORBIDDEN_CRATES: &[&str] = &["tokio", "axum", "hyper"];

/// Crate modules the core must not name, including the crate-root aliases of the service
/// modules (`skycompass::daemon` is `service::daemon`).
const FORBIDDEN_MODULES: &[&str] = &[
    "service",
    "publish",
    "source",
    "cli",
    "config",
    "daemon",
    "daemon_config",
    "frame_solver",
    "pipeline",
    "metrics",
    "position",
];

/// Removes `//` comments (doc comments included) from a line. A `//` inside a string literal
/// cuts the line short, which can only hide code, never invent a violation.
fn strip_comment(line: &str) -> &str {
    line.find("//").map_or(line, |i| &line[..i])
}

fn is_ident_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The identifier starting at byte `i` of `s`, if `i` starts one.
fn ident_at(s: &str, i: usize) -> Option<&str> {
    if s[..i].chars().next_back().is_some_and(is_ident_char) {
        return None;
    }
    let len = s[i..]
        .find(|c: char| !is_ident_char(c))
        .unwrap_or(s.len() - i);
    (len > 0).then(|| &s[i..i + len])
}

/// The forbidden names a piece of code (comments already removed) refers to, with the byte
/// offset of each: forbidden crates anywhere as an identifier, `std::net` / `core::net`, and
/// forbidden modules after `crate::` or `super::`, also inside a `crate::{…}` group that may
/// span several lines.
fn violations(code: &str) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    for (i, _) in code.char_indices() {
        let Some(word) = ident_at(code, i) else {
            continue;
        };
        let rest = &code[i + word.len()..];
        if FORBIDDEN_CRATES.contains(&word) {
            found.push((i, word.to_string()));
        }
        if (word == "std" || word == "core")
            && rest
                .trim_start()
                .strip_prefix("::")
                .is_some_and(|r| ident_at(r.trim_start(), 0) == Some("net"))
        {
            found.push((i, format!("{word}::net")));
        }
        // A `super` after `::` continues a path whose head was already followed.
        if (word == "crate" || word == "super") && !code[..i].trim_end().ends_with("::") {
            for module in modules_after(rest) {
                if FORBIDDEN_MODULES.contains(&module) {
                    found.push((i, format!("{word}::{module}")));
                }
            }
        }
    }
    found
}

/// The names only, for the tests of the check.
fn names(code: &str) -> Vec<String> {
    violations(code).into_iter().map(|(_, v)| v).collect()
}

/// The first path segments after `::` that follows `crate` or `super`: one name, or every
/// top-level name of a `{…}` group (nested groups are skipped, `super::super::` is followed).
fn modules_after(rest: &str) -> Vec<&str> {
    let Some(r) = rest.trim_start().strip_prefix("::") else {
        return Vec::new();
    };
    let r = r.trim_start();
    if let Some(group) = r.strip_prefix('{') {
        let mut names = Vec::new();
        let mut depth = 0usize;
        let mut expect_name = true;
        for (i, c) in group.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => break,
                '}' => depth -= 1,
                ',' if depth == 0 => expect_name = true,
                c if depth == 0 && expect_name && is_ident_char(c) => {
                    if let Some(name) = ident_at(group, i) {
                        names.push(name);
                        expect_name = false;
                    }
                }
                _ => {}
            }
        }
        return names;
    }
    match ident_at(r, 0) {
        Some("super") => modules_after(&r["super".len()..]),
        Some(name) => vec![name],
        None => Vec::new(),
    }
}

fn rust_files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<_> = std::fs::read_dir(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .map(|e| e.expect("directory entry").path())
            .collect();
        entries.sort();
        for entry in entries {
            rust_files(&entry, out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        out.push(path.to_path_buf());
    }
}

#[test]
fn the_numerical_core_imports_nothing_of_the_service_side() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    for entry in CORE {
        let path = src.join(entry);
        assert!(
            path.exists(),
            "{} is listed as core but missing",
            path.display()
        );
        rust_files(&path, &mut files);
    }
    assert!(files.len() >= 20, "only {} core files found", files.len());
    let mut report = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).expect("read a source file");
        let code = text
            .lines()
            .map(strip_comment)
            .collect::<Vec<_>>()
            .join("\n");
        for (offset, v) in violations(&code) {
            let line = code[..offset].matches('\n').count() + 1;
            report.push(format!("{}:{line}: {v}", file.display()));
        }
    }
    report.sort();
    report.dedup();
    assert!(
        report.is_empty(),
        "the numerical core must not use the service side, tokio or sockets:\n{}",
        report.join("\n")
    );
}

#[test]
fn the_check_finds_each_kind_of_violation_and_ignores_comments() {
    let cases = [
        ("use tokio::sync::mpsc;", vec!["tokio"]),
        ("let h = hyper::Request::new(());", vec!["hyper"]),
        ("use axum::Router;", vec!["axum"]),
        ("use std::net::UdpSocket;", vec!["std::net"]),
        ("let a: core::net::IpAddr;", vec!["core::net"]),
        (
            "use crate::service::metrics::Metrics;",
            vec!["crate::service"],
        ),
        ("crate::metrics::FailReason::of(e)", vec!["crate::metrics"]),
        (
            "use crate::{engine::Engine, publish::Health};",
            vec!["crate::publish"],
        ),
        (
            "use crate::{geometry::{sun, angles}, source::FrameSource};",
            vec!["crate::source"],
        ),
        ("use super::super::cli::Args;", vec!["super::cli"]),
        (
            "use crate::daemon_config::Config;",
            vec!["crate::daemon_config"],
        ),
        (
            "let c: crate::config::daemon::PublishSection;",
            vec!["crate::config"],
        ),
        ("use crate::geometry::sun::sun_position;", vec![]),
        ("use crate::formats::npy;", vec![]),
        ("let tokio_like = my_tokio + tokios;", vec![]),
        ("use crate::sourcery::Thing;", vec![]),
    ];
    for (code, want) in cases {
        assert_eq!(names(code), want, "{code}");
    }
    assert_eq!(strip_comment("//! runs without tokio"), "");
    assert_eq!(
        strip_comment("let x = 1; // no std::net here"),
        "let x = 1; "
    );
    let multi = "use crate::{\n    engine::Engine,\n    service::pipeline,\n};";
    assert_eq!(names(multi), vec!["crate::service"]);
    assert_eq!(violations(multi)[0].0, "use ".len());
}
