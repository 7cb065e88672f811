//! Polarization units and Stokes parameters (DESIGN.md §4).
//!
//! A polarization unit is one 2×2 block of the IMX250MZR mosaic: row 0 = [90°, 45°],
//! row 1 = [135°, 0°] as the sensor reads out. The camera can mirror its readout
//! (ReverseX / ReverseY); [`MosaicLayout`] says which raw position of a block carries which
//! polarizer and in which sense the polarizer angles run in the delivered image.

use serde::{Deserialize, Serialize};

/// Linear Stokes parameters of one unit, in units of full scale.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stokes {
    /// Total intensity s0.
    pub s0: f64,
    /// s1 = I0 − I90.
    pub s1: f64,
    /// s2 = I45 − I135.
    pub s2: f64,
}

impl Stokes {
    /// Stokes parameters from the four polarizer intensities [I0, I45, I90, I135] with ideal
    /// polarizers: s0 = ΣI/2, s1 = I0 − I90, s2 = I45 − I135.
    #[inline]
    pub fn from_intensities(i: [f64; 4]) -> Self {
        Self {
            s0: 0.5 * (i[0] + i[1] + i[2] + i[3]),
            s1: i[0] - i[2],
            s2: i[1] - i[3],
        }
    }

    /// Polarizer-frame angle of polarization ψ_pol = ½·atan2(s2, s1), radians.
    #[inline]
    pub fn aop(&self) -> f64 {
        0.5 * self.s2.atan2(self.s1)
    }

    /// Degree of linear polarization √(s1² + s2²)/s0 (0 for a dark unit).
    #[inline]
    pub fn dop(&self) -> f64 {
        if self.s0 > 0.0 {
            self.s1.hypot(self.s2) / self.s0
        } else {
            0.0
        }
    }
}

/// Sense in which the camera's polarizer angles run, as displayed (row 0 at the top).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AngleDirection {
    /// Counter-clockwise as displayed (from +u toward −v): the PHX050S-P's sense. In the camera
    /// frame the E-vector angle is then ψ_C = −ψ_pol.
    #[default]
    CounterClockwise,
    /// Clockwise as displayed (from +u toward +v): ψ_C = +ψ_pol.
    Clockwise,
}

/// The polarizer layout of a 2×2 block as delivered by the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MosaicLayout {
    /// For each raw position of a block in the order [(0,0), (0,1), (1,0), (1,1)], the index of
    /// its polarizer in [I0, I45, I90, I135].
    pub channel_of_position: [usize; 4],
    /// ψ_C = sign · ψ_pol.
    pub e_vector_sign: f64,
}

impl MosaicLayout {
    /// The layout of a mirrored readout whose pixels are read back in sensor geometry (the
    /// engine's [`crate::measure::Readout`]): the block's positions are mirrored, but the
    /// angles keep their physical sense, since every unit is seen where it sits on the sensor.
    pub fn for_readout(direction: AngleDirection, reverse_x: bool, reverse_y: bool) -> Self {
        let native = Self::new(direction, false, false);
        Self {
            e_vector_sign: native.e_vector_sign,
            ..Self::new(direction, reverse_x, reverse_y)
        }
    }

    /// The IMX250MZR layout for the given polarizer sense and camera readout mirroring, for a
    /// mirrored image taken as it is delivered (angles read in the mirrored image's axes).
    pub fn new(direction: AngleDirection, reverse_x: bool, reverse_y: bool) -> Self {
        // Native: row 0 = [90°, 45°], row 1 = [135°, 0°] → indices into [0, 45, 90, 135].
        const NATIVE: [[usize; 2]; 2] = [[2, 1], [3, 0]];
        let mut channel_of_position = [0usize; 4];
        for r in 0..2 {
            for c in 0..2 {
                let nr = r ^ usize::from(reverse_y);
                let nc = c ^ usize::from(reverse_x);
                channel_of_position[2 * r + c] = NATIVE[nr][nc];
            }
        }
        let mut sign = match direction {
            AngleDirection::CounterClockwise => -1.0,
            AngleDirection::Clockwise => 1.0,
        };
        // A mirrored readout reverses the sense of every angle; so does each mirror.
        if reverse_x != reverse_y {
            sign = -sign;
        }
        // Mirroring also swaps 45° and 135° relative to the delivered axes; the sense flip above
        // accounts for it because the channels keep their native labels.
        Self {
            channel_of_position,
            e_vector_sign: sign,
        }
    }

    /// Reorders the four raw values of a block (position order) into [I0, I45, I90, I135].
    #[inline]
    pub fn to_channels<T: Copy + Default>(&self, quad: [T; 4]) -> [T; 4] {
        let mut out = [T::default(); 4];
        for (p, v) in quad.into_iter().enumerate() {
            out[self.channel_of_position[p]] = v;
        }
        out
    }

    /// Inverse of [`MosaicLayout::to_channels`]: raw block positions from [I0, I45, I90, I135].
    #[inline]
    pub fn to_positions<T: Copy + Default>(&self, channels: [T; 4]) -> [T; 4] {
        let mut out = [T::default(); 4];
        for p in 0..4 {
            out[p] = channels[self.channel_of_position[p]];
        }
        out
    }
}

impl Default for MosaicLayout {
    fn default() -> Self {
        Self::new(AngleDirection::CounterClockwise, false, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Malus's law intensities for light of intensity `i`, DOP `d`, polarizer-frame angle `psi`.
    fn malus(i: f64, d: f64, psi: f64) -> [f64; 4] {
        [0.0f64, 45.0, 90.0, 135.0]
            .map(|a| 0.5 * i * (1.0 + d * (2.0 * (psi - a.to_radians())).cos()))
    }

    #[test]
    fn stokes_recovers_angle_and_degree() {
        for k in 0..36 {
            let psi = (k as f64 * 5.0 - 90.0 + 0.5).to_radians();
            let s = Stokes::from_intensities(malus(0.8, 0.35, psi));
            assert!((s.s0 - 0.8).abs() < 1e-12);
            assert!((s.dop() - 0.35).abs() < 1e-12);
            assert!(crate::geometry::angles::wrap_axial(s.aop() - psi).abs() < 1e-12);
        }
        assert_eq!(Stokes::default().dop(), 0.0);
    }

    #[test]
    fn native_layout_positions() {
        let l = MosaicLayout::default();
        // (0,0) = 90°, (0,1) = 45°, (1,0) = 135°, (1,1) = 0°.
        assert_eq!(l.channel_of_position, [2, 1, 3, 0]);
        assert_eq!(l.to_channels([90, 45, 135, 0]), [0, 45, 90, 135]);
        assert_eq!(l.to_positions([0, 45, 90, 135]), [90, 45, 135, 0]);
        assert_eq!(l.e_vector_sign, -1.0);
    }

    #[test]
    fn reverse_x_swaps_columns_and_sense() {
        let l = MosaicLayout::new(AngleDirection::CounterClockwise, true, false);
        assert_eq!(l.to_positions([0, 45, 90, 135]), [45, 90, 0, 135]);
        assert_eq!(l.e_vector_sign, 1.0);
        let both = MosaicLayout::new(AngleDirection::CounterClockwise, true, true);
        assert_eq!(both.to_positions([0, 45, 90, 135]), [0, 135, 45, 90]);
        assert_eq!(both.e_vector_sign, -1.0);
    }
}
