//! The sensor's geometry: the size of its frames, the lens, the polarizer mosaic, how the
//! frames are read out of the sensor (region of interest, mirroring) and how the camera sits on
//! the vehicle.
//!
//! One type, held by the engine ([`crate::engine::EngineConfig`]), the calibration
//! ([`crate::calibrate::CalibrateConfig`]) and the simulator ([`crate::sim::Camera`]), and
//! built from the configuration's `[sensor]`, `[polarizer]`, `[lens]` and `[mount]` sections in
//! one place ([`crate::config::Config::sensor_geometry`]), so that the tools cannot disagree on
//! what the camera is.

use crate::calibration::Calibration;
use crate::measure::{GeometryError, Readout, UnitGeometry};
use crate::optics::Lens;
use crate::stokes::{AngleDirection, MosaicLayout};

/// Width of the PHX050S-P's full sensor, raw pixels.
pub const PHX050S_WIDTH: u32 = 2448;
/// Height of the PHX050S-P's full sensor, raw pixels.
pub const PHX050S_HEIGHT: u32 = 2048;

/// How frames map onto the sky and the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorGeometry {
    /// Width of the frames, raw pixels.
    pub width: u32,
    /// Height of the frames, raw pixels.
    pub height: u32,
    /// Lens intrinsics in raw pixels of the full sensor.
    pub lens: Lens,
    /// Mosaic layout and polarizer sense of the frames' 2×2 blocks.
    pub layout: MosaicLayout,
    /// Vehicle forward clockwise from the image's up direction, degrees.
    pub mount_yaw_offset_deg: f64,
    /// How frames map onto the full sensor the lens and calibration refer to (a camera's ROI
    /// and mirroring); None when frames are the full, unmirrored sensor.
    pub readout: Option<Readout>,
}

impl Default for SensorGeometry {
    /// The PHX050S-P's full sensor behind the default fisheye, read out unmirrored.
    fn default() -> Self {
        Self {
            width: PHX050S_WIDTH,
            height: PHX050S_HEIGHT,
            lens: Lens::default_phx050s_fe185(),
            layout: MosaicLayout::default(),
            mount_yaw_offset_deg: 0.0,
            readout: None,
        }
    }
}

impl SensorGeometry {
    /// Frames of `width`×`height` raw pixels read out of the sensor through `readout` (None:
    /// the full sensor, unmirrored), with polarizers of sense `direction`. A mirrored readout
    /// is read back in sensor geometry: the units keep their true view directions and the
    /// polarizers their physical angles.
    pub fn read_out(
        lens: Lens,
        direction: AngleDirection,
        (width, height): (u32, u32),
        readout: Option<Readout>,
    ) -> Self {
        let (rx, ry) = readout.map_or((false, false), |r| (r.reverse_x, r.reverse_y));
        Self {
            width,
            height,
            lens,
            layout: MosaicLayout::for_readout(direction, rx, ry),
            mount_yaw_offset_deg: 0.0,
            readout,
        }
    }

    /// The size of the full sensor the lens and calibration refer to, raw pixels.
    pub fn sensor_size(&self) -> (u32, u32) {
        self.readout.map_or((self.width, self.height), |r| {
            (r.sensor_width, r.sensor_height)
        })
    }

    /// The units within `fov_deg` (full cone angle) of the optical axis, with their view
    /// directions and `calibration`'s corrections, addressed in the frames.
    pub fn units(
        &self,
        fov_deg: f64,
        calibration: Option<&Calibration>,
    ) -> Result<UnitGeometry, GeometryError> {
        UnitGeometry::build_with_readout(
            &self.lens,
            self.width,
            self.height,
            fov_deg,
            calibration,
            self.readout.as_ref(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mirrored_readout_keeps_the_physical_polarizer_sense() {
        let lens = Lens::default_phx050s_fe185();
        let mirrored = Readout {
            reverse_x: true,
            ..Readout::full(PHX050S_WIDTH, PHX050S_HEIGHT)
        };
        let g = SensorGeometry::read_out(
            lens,
            AngleDirection::CounterClockwise,
            (PHX050S_WIDTH, PHX050S_HEIGHT),
            Some(mirrored),
        );
        assert_eq!(
            g.layout,
            MosaicLayout::for_readout(AngleDirection::CounterClockwise, true, false)
        );
        assert_eq!(
            g.layout.e_vector_sign,
            MosaicLayout::default().e_vector_sign
        );
        assert_ne!(
            g.layout.channel_of_position,
            MosaicLayout::default().channel_of_position
        );
        let plain = SensorGeometry::read_out(
            lens,
            AngleDirection::CounterClockwise,
            (PHX050S_WIDTH, PHX050S_HEIGHT),
            None,
        );
        assert_eq!(plain, SensorGeometry::default());
    }

    #[test]
    fn a_region_of_interest_is_placed_on_the_full_sensor() {
        let roi = Readout {
            offset_x: 600,
            offset_y: 400,
            ..Readout::full(PHX050S_WIDTH, PHX050S_HEIGHT)
        };
        let g = SensorGeometry::read_out(
            Lens::default_phx050s_fe185(),
            AngleDirection::CounterClockwise,
            (1200, 1200),
            Some(roi),
        );
        assert_eq!((g.width, g.height), (1200, 1200));
        assert_eq!(g.sensor_size(), (PHX050S_WIDTH, PHX050S_HEIGHT));
        // The ROI holds the 60° around the axis, so every unit of that cone is addressed.
        let full = SensorGeometry::default().units(60.0, None).unwrap();
        let cut = g.units(60.0, None).unwrap();
        assert_eq!(cut.len(), full.len());
        assert!(cut.rows.iter().all(|&r| r < 600) && cut.cols.iter().all(|&c| c < 600));
    }
}
