//! The systemd unit as shipped: `systemd-analyze security --offline=yes` rates its exposure at
//! most 1.5, and it points at the README that install.sh installs.

use std::path::Path;
use std::process::Command;

#[test]
fn the_unit_is_hardened_to_an_exposure_of_at_most_1_5() {
    let unit = Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd/skycompass.service");
    let out = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(&unit)
        .output()
        .expect("systemd-analyze (Debian package systemd)");
    let text = String::from_utf8_lossy(&out.stdout);
    let score: f64 = text
        .lines()
        .find_map(|l| l.split("exposure level for skycompass.service: ").nth(1))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no exposure level in {text}"));
    println!("systemd-analyze security --offline=yes: {score}");
    assert!(score <= 1.5, "exposure {score}:\n{text}");
}

#[test]
fn install_sh_installs_what_the_unit_points_at() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let unit = std::fs::read_to_string(root.join("systemd/skycompass.service")).unwrap();
    let install = std::fs::read_to_string(root.join("systemd/install.sh")).unwrap();
    let doc = unit
        .lines()
        .find_map(|l| l.strip_prefix("Documentation=file://"))
        .expect("Documentation=");
    assert!(
        install.contains(&format!("README.md {doc}")),
        "install.sh does not install {doc}"
    );
    let exec = unit
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .and_then(|l| l.split_whitespace().next())
        .expect("ExecStart=");
    assert!(install.contains(exec), "install.sh does not install {exec}");
}
