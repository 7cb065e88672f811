//! The daemon's engines, one per frame geometry: the configured sensor's, and one for each
//! readout (ROI, mirroring) the source delivers frames in. A frame whose readout does not fit
//! the configured sensor, or leaves too few units in the field of view, is refused by itself;
//! the engines of the other frames are untouched by it.

use crate::config::Config;
use crate::engine::Engine;
use crate::source::SourceGeometry;

/// Engines kept for readouts other than the configured one (the oldest built is dropped).
pub const MAX_READOUT_ENGINES: usize = 4;
/// Refused readouts remembered, so that a stream of them is not rebuilt frame after frame.
const MAX_REFUSED: usize = 16;

/// Engines by frame geometry.
pub struct Engines {
    configured: Engine,
    readouts: Vec<(SourceGeometry, Engine)>,
    refused: Vec<(SourceGeometry, String)>,
}

/// Checks that a frame's readout lies on the configured sensor.
pub fn check_geometry(cfg: &Config, g: &SourceGeometry) -> Result<(), String> {
    let r = &g.readout;
    let (sw, sh) = (cfg.sensor.width, cfg.sensor.height);
    if (r.sensor_width, r.sensor_height) != (sw, sh) {
        return Err(format!(
            "the frame's readout declares a {}×{} sensor; the configured sensor is {sw}×{sh}",
            r.sensor_width, r.sensor_height
        ));
    }
    let fits = |offset: u32, size: u32, full: u32| {
        offset.is_multiple_of(2)
            && size.is_multiple_of(2)
            && offset.checked_add(size).is_some_and(|e| e <= full)
    };
    if !fits(r.offset_x, g.width, sw) || !fits(r.offset_y, g.height, sh) {
        return Err(format!(
            "the frame's ROI ({}×{} at offset {}, {}) does not lie on the {sw}×{sh} sensor in \
             whole 2×2 units",
            g.width, g.height, r.offset_x, r.offset_y
        ));
    }
    Ok(())
}

impl Engines {
    /// The engines of a configuration whose own engine is `configured`.
    pub fn new(configured: Engine) -> Self {
        Self {
            configured,
            readouts: Vec::new(),
            refused: Vec::new(),
        }
    }

    /// The engine for frames of `geometry` (`None`: the configured sensor), built from `cfg`
    /// the first time; Err with the reason for a readout that is refused.
    pub fn for_geometry(
        &mut self,
        cfg: &Config,
        geometry: Option<SourceGeometry>,
    ) -> Result<&mut Engine, String> {
        let Some(g) = geometry else {
            return Ok(&mut self.configured);
        };
        if let Some((_, why)) = self.refused.iter().find(|(r, _)| *r == g) {
            return Err(why.clone());
        }
        if let Some(i) = self.readouts.iter().position(|(r, _)| *r == g) {
            return Ok(&mut self.readouts[i].1);
        }
        let built = check_geometry(cfg, &g).and_then(|()| {
            let e = crate::daemon::engine_for(cfg, Some(g)).map_err(|e| e.to_string())?;
            let units = e.units_in_fov();
            if units < cfg.quality.min_units {
                return Err(format!(
                    "the frame's readout leaves {units} units in the field of view, fewer than \
                     quality.min_units = {}",
                    cfg.quality.min_units
                ));
            }
            Ok(e)
        });
        match built {
            Ok(e) => {
                tracing::info!(geometry = ?g, units = e.units_in_fov(), "engine rebuilt for the frame's readout");
                if self.readouts.len() == MAX_READOUT_ENGINES {
                    self.readouts.remove(0);
                }
                self.readouts.push((g, e));
                let last = self.readouts.len() - 1;
                Ok(&mut self.readouts[last].1)
            }
            Err(why) => {
                tracing::warn!(geometry = ?g, "frames of this readout are refused: {why}");
                if self.refused.len() == MAX_REFUSED {
                    self.refused.remove(0);
                }
                self.refused.push((g, why.clone()));
                Err(why)
            }
        }
    }
}
