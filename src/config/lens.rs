//! `[lens]`: the lens model and its intrinsics in raw pixels of the full sensor.

use super::{invalid, ConfigError};
use crate::optics::{Lens, FE185C057HA_FOCAL_LENGTH_M, PHX050S_PIXEL_PITCH_M};
use serde::{Deserialize, Serialize};

/// Which lens model `[lens]` describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LensModel {
    /// Ideal equidistant fisheye r = f·θ: keys `f`, `cx`, `cy`.
    #[default]
    Equidistant,
    /// OpenCV fisheye (Kannala–Brandt): keys `fx`, `fy`, `cx`, `cy`, `k = [k1, k2, k3, k4]`.
    Fisheye,
    /// OpenCV pinhole with radial-tangential distortion: keys `fx`, `fy`, `cx`, `cy`, `k1`,
    /// `k2`, `p1`, `p2`, `k3`.
    Pinhole,
}

impl LensModel {
    /// The name used in the file.
    pub fn name(&self) -> &'static str {
        match self {
            LensModel::Equidistant => "equidistant",
            LensModel::Fisheye => "fisheye",
            LensModel::Pinhole => "pinhole",
        }
    }
}

/// `[lens]`: the model and its intrinsics in raw pixels. Keys of other models are refused;
/// keys left out take the default lens's values (focal lengths f, principal point) or zero
/// (distortion).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LensSection {
    /// The lens model.
    pub model: LensModel,
    /// Equidistant focal length, raw pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f: Option<f64>,
    /// Focal length along u, raw pixels (fisheye, pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    /// Focal length along v, raw pixels (fisheye, pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    /// Principal point column, raw pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point row, raw pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Kannala–Brandt coefficients `[k1, k2, k3, k4]` (fisheye).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k: Option<[f64; 4]>,
    /// Radial r² coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Radial r⁴ coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// First tangential coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    /// Second tangential coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
    /// Radial r⁶ coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k3: Option<f64>,
}

impl LensSection {
    /// The section describing `lens` with every key written out.
    pub fn from_lens(lens: &Lens) -> Self {
        let mut s = Self::default();
        match *lens {
            Lens::Equidistant { f, cx, cy } => {
                s.model = LensModel::Equidistant;
                s.f = Some(f);
                s.cx = Some(cx);
                s.cy = Some(cy);
            }
            Lens::Fisheye { fx, fy, cx, cy, k } => {
                s.model = LensModel::Fisheye;
                (s.fx, s.fy, s.cx, s.cy, s.k) = (Some(fx), Some(fy), Some(cx), Some(cy), Some(k));
            }
            Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1,
                k2,
                p1,
                p2,
                k3,
            } => {
                s.model = LensModel::Pinhole;
                (s.fx, s.fy, s.cx, s.cy) = (Some(fx), Some(fy), Some(cx), Some(cy));
                (s.k1, s.k2, s.p1, s.p2, s.k3) = (Some(k1), Some(k2), Some(p1), Some(p2), Some(k3));
            }
        }
        s
    }

    /// The lens, after checking that only the model's keys are present and its values usable.
    pub fn to_lens(&self) -> Result<Lens, ConfigError> {
        let present: [(&str, bool); 11] = [
            ("f", self.f.is_some()),
            ("fx", self.fx.is_some()),
            ("fy", self.fy.is_some()),
            ("cx", self.cx.is_some()),
            ("cy", self.cy.is_some()),
            ("k", self.k.is_some()),
            ("k1", self.k1.is_some()),
            ("k2", self.k2.is_some()),
            ("p1", self.p1.is_some()),
            ("p2", self.p2.is_some()),
            ("k3", self.k3.is_some()),
        ];
        let allowed: &[&str] = match self.model {
            LensModel::Equidistant => &["f", "cx", "cy"],
            LensModel::Fisheye => &["fx", "fy", "cx", "cy", "k"],
            LensModel::Pinhole => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"],
        };
        if let Some((name, _)) = present
            .iter()
            .find(|(name, set)| *set && !allowed.contains(name))
        {
            return Err(invalid(
                &format!("lens.{name}"),
                format!(
                    "lens.{name}: not a parameter of the {} lens model (its keys: {})",
                    self.model.name(),
                    allowed.join(", ")
                ),
            ));
        }
        let f0 = FE185C057HA_FOCAL_LENGTH_M / PHX050S_PIXEL_PITCH_M;
        let (cx0, cy0) = Lens::default_phx050s_fe185().principal_point();
        let cx = self.cx.unwrap_or(cx0);
        let cy = self.cy.unwrap_or(cy0);
        let fx = self.fx.unwrap_or(f0);
        let fy = self.fy.unwrap_or(f0);
        let lens = match self.model {
            LensModel::Equidistant => Lens::Equidistant {
                f: self.f.unwrap_or(f0),
                cx,
                cy,
            },
            LensModel::Fisheye => Lens::Fisheye {
                fx,
                fy,
                cx,
                cy,
                k: self.k.unwrap_or([0.0; 4]),
            },
            LensModel::Pinhole => Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1: self.k1.unwrap_or(0.0),
                k2: self.k2.unwrap_or(0.0),
                p1: self.p1.unwrap_or(0.0),
                p2: self.p2.unwrap_or(0.0),
                k3: self.k3.unwrap_or(0.0),
            },
        };
        lens.validate().map_err(|e| {
            let key = match &e {
                crate::optics::OpticsError::InvalidLensParameter { name, .. } => {
                    format!("lens.{}", name.split('[').next().unwrap_or(name))
                }
                _ => "lens".to_string(),
            };
            invalid(&key, format!("{key}: {e}"))
        })?;
        Ok(lens)
    }
}
