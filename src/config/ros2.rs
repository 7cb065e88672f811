//! `[publish.ros2]`: the heading on ROS 2 topics over DDS (the `ros2` cargo feature). The
//! section is read, checked and documented in every build; a build without the feature
//! refuses `enabled = true` by name.

use super::{invalid, ConfigError};
use serde::{Deserialize, Serialize};

/// Delivery of the `Imu` topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Ros2Reliability {
    /// Samples may be lost (ROS 2's sensor-data profile); a reliable subscriber does not
    /// match it.
    #[default]
    BestEffort,
    /// Lost samples are resent; every subscriber matches it.
    Reliable,
}

/// Largest DDS domain id: the RTPS port mapping (7400 + 250 · domain + …) leaves the port
/// range above it.
pub const MAX_DOMAIN_ID: u16 = 232;
/// Largest history depth of the topics, samples.
pub const MAX_HISTORY_DEPTH: u32 = 1000;
/// Longest period of the diagnostics, seconds.
pub const MAX_DIAGNOSTICS_PERIOD_S: f64 = 60.0;
/// Longest name, topic or frame id, characters.
pub const MAX_NAME_LEN: usize = 255;

/// `[publish.ros2]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Section {
    /// Publish on ROS 2 topics.
    pub enabled: bool,
    /// DDS domain (`ROS_DOMAIN_ID`), in [0, [`MAX_DOMAIN_ID`]].
    pub domain_id: u16,
    /// The node's name (one ROS name token).
    pub node_name: String,
    /// The node's namespace (absolute: `/` or `/a/b`); relative topic names resolve in it.
    pub namespace: String,
    /// `header.frame_id` of the messages: the camera's body frame (x forward, y left, z up).
    pub frame_id: String,
    /// `sensor_msgs/msg/Imu` topic (relative to the namespace unless it starts with `/`).
    pub imu_topic: String,
    /// `diagnostic_msgs/msg/DiagnosticArray` topic.
    pub diagnostics_topic: String,
    /// Delivery of the `Imu` topic (the diagnostics are always reliable, as
    /// `diagnostic_aggregator` subscribes).
    pub reliability: Ros2Reliability,
    /// Samples each topic keeps (KEEP_LAST), in [1, [`MAX_HISTORY_DEPTH`]].
    pub history_depth: u32,
    /// 1-σ of the attitude reference's roll and pitch, degrees, in (0, 90]: their variance
    /// in `orientation_covariance` while a frame is levelled with an attitude.
    pub attitude_std_deg: f64,
    /// Least time between two diagnostics while their level stays the same, seconds, in
    /// [0, [`MAX_DIAGNOSTICS_PERIOD_S`]] (0: with every report). A change of level is
    /// published at once.
    pub diagnostics_period_s: f64,
}

impl Default for Ros2Section {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: 0,
            node_name: "skycompass".into(),
            namespace: "/skycompass".into(),
            frame_id: "skycompass_link".into(),
            imu_topic: "imu".into(),
            diagnostics_topic: "/diagnostics".into(),
            reliability: Ros2Reliability::BestEffort,
            history_depth: 5,
            attitude_std_deg: 1.0,
            diagnostics_period_s: 1.0,
        }
    }
}

/// Whether `token` is one ROS name token: a letter or `_`, then letters, digits and `_`.
fn is_token(token: &str) -> bool {
    let mut chars = token.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Why `name` is not a ROS 2 name of the kind asked for, if it is not.
fn name_problem(name: &str, absolute: bool, tokens: bool) -> Option<String> {
    if name.len() > MAX_NAME_LEN {
        return Some(format!("longer than {MAX_NAME_LEN} characters"));
    }
    if absolute && !name.starts_with('/') {
        return Some("must start with /".into());
    }
    let rest = name.strip_prefix('/').unwrap_or(name);
    if rest.is_empty() {
        // "/" alone: the root namespace.
        return (!absolute || !tokens).then(|| "is empty".into());
    }
    if !tokens && rest.contains('/') {
        return Some("must be one token (letters, digits, _), without /".into());
    }
    match rest.split('/').find(|t| !is_token(t)) {
        Some("") => Some("has an empty token (// or a trailing /)".into()),
        Some(t) => Some(format!(
            "token \"{t}\" must start with a letter or _ and hold only letters, digits and _"
        )),
        None => None,
    }
}

/// Why `id` is not a usable frame id, if it is not: tf2's frame ids have no leading `/` and
/// no spaces.
fn frame_id_problem(id: &str) -> Option<String> {
    if id.is_empty() {
        return Some("is empty".into());
    }
    if id.len() > MAX_NAME_LEN {
        return Some(format!("longer than {MAX_NAME_LEN} characters"));
    }
    if id.starts_with('/') {
        return Some("must not start with / (tf2 frame ids are relative)".into());
    }
    id.chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/')))
        .map(|c| format!("character {c:?} is not a letter, digit, _, -, . or /"))
}

/// Checks `[publish.ros2]`, naming the first bad key.
pub(super) fn validate(s: &Ros2Section) -> Result<(), ConfigError> {
    validate_for(s, cfg!(feature = "ros2"))
}

/// [`validate`] for a build with (`built_with_ros2`) or without the `ros2` feature.
fn validate_for(s: &Ros2Section, built_with_ros2: bool) -> Result<(), ConfigError> {
    let bad = |key: &str, detail: String| Err(invalid(&format!("publish.ros2.{key}"), detail));
    if s.enabled && !built_with_ros2 {
        return bad(
            "enabled",
            "enabled = true, but this build has no ROS 2 support (build with the cargo feature \
             ros2)"
                .into(),
        );
    }
    if s.domain_id > MAX_DOMAIN_ID {
        return bad(
            "domain_id",
            format!(
                "domain_id = {}: must be in [0, {MAX_DOMAIN_ID}]",
                s.domain_id
            ),
        );
    }
    if !(1..=MAX_HISTORY_DEPTH).contains(&s.history_depth) {
        return bad(
            "history_depth",
            format!(
                "history_depth = {}: must be in [1, {MAX_HISTORY_DEPTH}]",
                s.history_depth
            ),
        );
    }
    let a = s.attitude_std_deg;
    if !(a.is_finite() && a > 0.0 && a <= 90.0) {
        return bad(
            "attitude_std_deg",
            format!("attitude_std_deg = {a}: must be in (0, 90] degrees"),
        );
    }
    let p = s.diagnostics_period_s;
    if !(p.is_finite() && (0.0..=MAX_DIAGNOSTICS_PERIOD_S).contains(&p)) {
        return bad(
            "diagnostics_period_s",
            format!("diagnostics_period_s = {p}: must be in [0, {MAX_DIAGNOSTICS_PERIOD_S}] s"),
        );
    }
    for (key, value, absolute, tokens) in [
        ("node_name", &s.node_name, false, false),
        ("namespace", &s.namespace, true, true),
        ("imu_topic", &s.imu_topic, false, true),
        ("diagnostics_topic", &s.diagnostics_topic, false, true),
    ] {
        if let Some(why) = name_problem(value, absolute, tokens) {
            return bad(key, format!("{key} = \"{value}\": {why}"));
        }
    }
    if let Some(why) = frame_id_problem(&s.frame_id) {
        return bad("frame_id", format!("frame_id = \"{}\": {why}", s.frame_id));
    }
    Ok(())
}

impl Ros2Section {
    /// The fully qualified name of `topic` (`imu_topic` or `diagnostics_topic`): itself when
    /// absolute, else under the namespace.
    pub fn resolve(&self, topic: &str) -> String {
        if topic.starts_with('/') {
            topic.to_string()
        } else {
            format!("{}/{topic}", self.namespace.trim_end_matches('/'))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_ros_2_rules() {
        let ok = Ros2Section::default();
        validate(&ok).unwrap();
        assert_eq!(ok.resolve(&ok.imu_topic), "/skycompass/imu");
        assert_eq!(ok.resolve(&ok.diagnostics_topic), "/diagnostics");
        let root = Ros2Section {
            namespace: "/".into(),
            ..Ros2Section::default()
        };
        validate(&root).unwrap();
        assert_eq!(root.resolve("imu/data"), "/imu/data");
        for (key, value) in [
            ("node_name", "sky/compass"),
            ("node_name", "1sky"),
            ("node_name", ""),
            ("namespace", "skycompass"),
            ("namespace", "/a//b"),
            ("namespace", "/a/"),
            ("imu_topic", "imu data"),
            ("imu_topic", "/"),
            ("imu_topic", "imu/"),
            ("diagnostics_topic", "/diag-nostics"),
            ("frame_id", ""),
            ("frame_id", "/base_link"),
            ("frame_id", "base link"),
        ] {
            let mut s = Ros2Section::default();
            match key {
                "node_name" => s.node_name = value.into(),
                "namespace" => s.namespace = value.into(),
                "imu_topic" => s.imu_topic = value.into(),
                "diagnostics_topic" => s.diagnostics_topic = value.into(),
                _ => s.frame_id = value.into(),
            }
            let e = validate(&s).unwrap_err();
            assert_eq!(
                e.key(),
                Some(format!("publish.ros2.{key}").as_str()),
                "{value}: {e}"
            );
        }
        let long = Ros2Section {
            frame_id: "f".repeat(MAX_NAME_LEN + 1),
            ..Ros2Section::default()
        };
        assert!(validate(&long).is_err());
    }

    #[test]
    fn a_build_without_ros_2_refuses_to_enable_it() {
        let on = Ros2Section {
            enabled: true,
            ..Ros2Section::default()
        };
        validate_for(&on, true).unwrap();
        let e = validate_for(&on, false).unwrap_err();
        assert_eq!(e.key(), Some("publish.ros2.enabled"), "{e}");
        assert!(e.to_string().contains("cargo feature ros2"), "{e}");
        // Off, the section is accepted by either build.
        validate_for(&Ros2Section::default(), false).unwrap();
    }
}
