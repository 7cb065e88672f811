//! What a live view shows of one frame: the measured AOP, the DOP and the fit's AOP residual
//! on a subsampled grid of the engine's units, with the sky's geometry (FOV circle, the fitted
//! solar meridian, the sun, the neutral points) in the same grid coordinates. No I/O: the
//! service captures a [`SkyView`] on the processing thread when a viewer asks for one, and
//! renders it ([`SkyView::render`]) elsewhere.
//!
//! The grid takes every `stride`-th unit row and column of the engine's FOV, so that its
//! larger side has at most [`MAX_CELLS`] cells whatever the sensor: a capture reads at most
//! [`MAX_CELLS`]² units.

use super::aop::residual_range;
use super::sky::{self, Colormap, OverlayGeometry, Overlays, Reduce, SkyGrid, SkyImageError};
use crate::engine::Engine;
use crate::geometry::coordinates::{levelling_rotation, stereo, transfer_axial, Tilt, C64};
use crate::measure::UnitGeometry;
use crate::pixel::{PixelError, RawFrame};
use crate::sky::{neutral_points, ModelField, SunPos};
use image::{GrayImage, RgbImage};

/// Most cells on the larger side of a view's grid.
pub const MAX_CELLS: usize = 180;

/// One frame as a live view shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct SkyView {
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Unit rows and columns between two cells.
    pub stride: u32,
    /// Measured AOP per cell: the E-vector angle in the camera's ζ-plane, degrees in
    /// (−90°, 90°]; NaN where the unit is dark or saturated (or outside the FOV).
    pub aop_deg: Vec<f32>,
    /// Degree of linear polarization per cell, clipped to [0, 1]; NaN where the unit is dark.
    pub dop: Vec<f32>,
    /// The fit's residual per cell (model − measured AOP, wrapped to ±90°), degrees; NaN
    /// where the unit would not enter the fit or there is no fit.
    pub residual_deg: Vec<f32>,
    /// Whether the frame had a fit (the residual and the model's overlays exist).
    pub fitted: bool,
    /// The sky's geometry in cell coordinates (a cell's centre at (x + 0.5, y + 0.5)): the
    /// FOV circle always, the solar meridian, the sun and the neutral points with a fit.
    pub overlays: Overlays,
}

/// The three sky images of a view, rendered.
#[derive(Debug, Clone)]
pub struct SkyImages {
    /// Measured AOP with the overlays.
    pub aop: RgbImage,
    /// DOP with the FOV circle.
    pub dop: RgbImage,
    /// Residual with the overlays (None without a fit).
    pub residual: Option<RgbImage>,
    /// The residual's colour range, ± degrees.
    pub residual_range_deg: f64,
}

/// `x` wrapped to (−90, 90].
fn wrap_axial_deg(x: f64) -> f64 {
    let r = (x + 90.0).rem_euclid(180.0) - 90.0;
    if r == -90.0 {
        90.0
    } else {
        r
    }
}

/// Which units a [`SkyView`] of a unit table reads, and the cell each goes to: every
/// `stride`-th unit row and column of the FOV, found in one pass over the table. Made once per
/// engine ([`ViewGrid::of`]), so that a capture reads its grid's units and no others.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewGrid {
    /// The FOV's first unit row and column.
    r0: u32,
    c0: u32,
    /// Unit rows and columns between two cells.
    stride: u32,
    /// Cells per row, and rows.
    width: usize,
    height: usize,
    /// (unit index, cell) of every unit on the grid, in the table's order.
    units: Vec<(u32, u32)>,
    /// Units in the table it was made of.
    of_units: usize,
}

impl ViewGrid {
    /// The grid of `g` (None when the FOV holds no unit, or more than 2³² of them).
    pub fn of(g: &UnitGeometry) -> Option<Self> {
        let r0 = *g.rows.iter().min()?;
        let r1 = *g.rows.iter().max()?;
        let c0 = *g.cols.iter().min()?;
        let c1 = *g.cols.iter().max()?;
        let extent = (r1 - r0 + 1).max(c1 - c0 + 1) as usize;
        let stride = extent.div_ceil(MAX_CELLS).max(1) as u32;
        let width = ((c1 - c0) / stride + 1) as usize;
        let height = ((r1 - r0) / stride + 1) as usize;
        let mut units = Vec::new();
        for (i, (&r, &c)) in g.rows.iter().zip(&g.cols).enumerate() {
            let (r, c) = (r - r0, c - c0);
            if r % stride == 0 && c % stride == 0 {
                let cell = (r / stride) as usize * width + (c / stride) as usize;
                units.push((u32::try_from(i).ok()?, u32::try_from(cell).ok()?));
            }
        }
        Some(Self {
            r0,
            c0,
            stride,
            width,
            height,
            units,
            of_units: g.len(),
        })
    }

    /// Cells per row and rows.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
}

impl SkyView {
    /// The view of `frame` as `engine` measured it: `fitted` when the engine's last fit
    /// ([`Engine::last_fit`]) is this frame's, `tilt` the roll and pitch it was solved with.
    /// None when the frame does not have the engine's size or the FOV holds no unit.
    pub fn capture(
        engine: &Engine,
        frame: &RawFrame<'_>,
        fitted: bool,
        tilt: Option<Tilt>,
    ) -> Option<Self> {
        Self::capture_on(
            &ViewGrid::of(engine.geometry())?,
            engine,
            frame,
            fitted,
            tilt,
        )
    }

    /// [`SkyView::capture`] on a grid made before ([`ViewGrid::of`] the engine's geometry):
    /// reads only the grid's units. None also when `grid` is not the engine's.
    pub fn capture_on(
        grid: &ViewGrid,
        engine: &Engine,
        frame: &RawFrame<'_>,
        fitted: bool,
        tilt: Option<Tilt>,
    ) -> Option<Self> {
        let cfg = engine.config();
        let g = engine.geometry();
        if frame.width() != cfg.sensor.width
            || frame.height() != cfg.sensor.height
            || g.is_empty()
            || grid.of_units != g.len()
        {
            return None;
        }
        let ViewGrid {
            r0,
            c0,
            stride,
            width,
            height,
            ..
        } = *grid;
        let mut aop = vec![f32::NAN; width * height];
        let mut dop = vec![f32::NAN; width * height];
        let mut residual = vec![f32::NAN; width * height];

        let layout = &cfg.sensor.layout;
        let mut position_of = [0usize; 4];
        for (p, &c) in layout.channel_of_position.iter().enumerate() {
            position_of[c] = p;
        }
        let scale = 1.0 / f64::from(frame.format().max_value());
        let max = frame.format().max_value();
        let filter = &cfg.filter;
        let level = tilt.filter(|t| !t.is_level());
        let rotation = level.map(|t| levelling_rotation(cfg.sensor.mount_yaw_offset_deg, t));
        let params = engine.last_fit().filter(|_| fitted);
        let model =
            params.map(|p| ModelField::new(cfg.solver.model, SunPos::new(p.chi, p.beta), p.atmos));
        for &(i, cell) in &grid.units {
            let (i, cell) = (i as usize, cell as usize);
            let Some(q) = frame.get_unit(g.rows[i], g.cols[i]) else {
                continue;
            };
            let ch = position_of.map(|p| f64::from(q[p]) * scale);
            let (s0, s1, s2) = match g.correction.as_ref().map(|f| &f[i]) {
                None => (0.5 * ch.iter().sum::<f64>(), ch[0] - ch[2], ch[1] - ch[3]),
                Some(f) => {
                    let row = |k: usize| {
                        (0..4).map(|j| f64::from(f[4 * k + j]) * ch[j]).sum::<f64>()
                            + f64::from(f[12 + k])
                    };
                    (row(0), row(1), row(2))
                }
            };
            if s0 < filter.dark_floor {
                continue;
            }
            // (No hypot: s1, s2 are of the order of s0, far from overflow.)
            let p = (s1 * s1 + s2 * s2).sqrt() / s0;
            dop[cell] = p.clamp(0.0, 1.0) as f32;
            let saturated = q.iter().any(|&v| v >= max);
            if saturated || p <= 0.0 {
                continue;
            }
            let mut m = C64::new(s1, layout.e_vector_sign * s2);
            if let Some(t) = &g.image_to_zeta {
                m *= t[i];
            }
            aop[cell] = wrap_axial_deg(0.5 * m.arg().to_degrees()) as f32;
            let Some(field) = model.filter(|_| p >= filter.dop_floor) else {
                continue;
            };
            // The residual where the fit saw it: in the levelled frame when tilted (the
            // transfer takes a unit doubled angle; level, only m's angle is used).
            let (d, z, m) = match &rotation {
                None => (g.dirs[i], g.zeta[i], m),
                Some(rot) => match transfer_axial(rot, &g.dirs[i], m / m.norm())
                    .and_then(|(d2, m2)| stereo(&d2).map(|z2| (d2, z2, m2)))
                {
                    Some(v) => v,
                    None => continue,
                },
            };
            let w = field.at(&d, z);
            if w.norm_sqr() > 0.0 {
                // Model − measured: half the angle of w·m̄, one atan2.
                residual[cell] = wrap_axial_deg(0.5 * (w * m.conj()).arg().to_degrees()) as f32;
            }
        }

        let overlays = if cfg.sensor.readout.is_some_and(|r| {
            r.offset_x != 0
                || r.offset_y != 0
                || r.reverse_x
                || r.reverse_y
                || (r.sensor_width, r.sensor_height) != (cfg.sensor.width, cfg.sensor.height)
        }) {
            // The grid is the delivered frame's, the lens the full sensor's.
            Overlays::default()
        } else {
            let sun = params.map_or(SunPos::new(0.0, -1.0), |p| SunPos::new(p.chi, p.beta));
            let mut o = Overlays::compute(&OverlayGeometry {
                lens: &cfg.sensor.lens,
                fov_deg: cfg.fov_deg,
                origin: (r0, c0),
                sun,
                camera_from_level: rotation.map(|r| r.transpose()),
                neutral_zetas: params
                    .filter(|_| cfg.solver.model.has_neutral_points())
                    .map(|p| {
                        neutral_points(&sun, &cfg.solver.model.effective(p.atmos)).zetas(sun.chi)
                    }),
            });
            if params.is_none() {
                o.meridian.clear();
                o.sun = None;
                o.neutral_points.clear();
            }
            o.map_points(|(x, y)| {
                let s = f64::from(stride);
                ((x + 0.5) / s - 0.5, (y + 0.5) / s - 0.5)
            });
            o
        };
        Some(Self {
            width,
            height,
            stride,
            aop_deg: aop,
            dop,
            residual_deg: residual,
            fitted: params.is_some(),
            overlays,
        })
    }

    /// The three images, each scaled to fit `max_side` pixels (at least the grid's size).
    pub fn render(&self, max_side: u32) -> Result<SkyImages, SkyImageError> {
        let side = max_side.max(self.width.max(self.height) as u32);
        let size = sky::fit(self.width, self.height, side, side);
        let grid = |values| SkyGrid {
            width: self.width,
            height: self.height,
            values,
        };
        let aop = sky::render(
            &grid(&self.aop_deg),
            &Colormap::Aop,
            Reduce::Nearest,
            size,
            Some(&self.overlays),
        )?;
        let fov_only = Overlays {
            fov_circle: self.overlays.fov_circle.clone(),
            ..Overlays::default()
        };
        let dop = sky::render(
            &grid(&self.dop),
            &Colormap::DOP,
            Reduce::Nearest,
            size,
            Some(&fov_only),
        )?;
        let range = residual_range(&self.residual_deg);
        let residual = if self.fitted {
            Some(sky::render(
                &grid(&self.residual_deg),
                &Colormap::Diverging { range },
                Reduce::Nearest,
                size,
                Some(&self.overlays),
            )?)
        } else {
            None
        };
        Ok(SkyImages {
            aop,
            dop,
            residual,
            residual_range_deg: range,
        })
    }
}

/// A frame's raw mosaic as an 8-bit grayscale image, unchanged but for the bit depth (deeper
/// formats keep their top 8 bits).
pub fn raw_mosaic(frame: &RawFrame<'_>) -> GrayImage {
    let shift = frame.format().bits().saturating_sub(8);
    GrayImage::from_fn(frame.width(), frame.height(), |x, y| {
        image::Luma([(frame.pixel(x, y) >> shift).min(255) as u8])
    })
}

/// [`raw_mosaic`] of a copied frame's bytes.
pub fn raw_mosaic_of(
    width: u32,
    height: u32,
    format: crate::pixel::PixelFormat,
    data: &[u8],
) -> Result<GrayImage, PixelError> {
    Ok(raw_mosaic(&RawFrame::new(width, height, format, data)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{EngineConfig, FrameContext};
    use crate::figures::sky::SunMark;
    use crate::geometry::coordinates::sun_direction;
    use crate::geometry::sun::SunAngles;
    use crate::sim::{render, Camera, Scene};

    #[test]
    fn a_view_of_a_solved_sky_has_a_small_residual_and_the_sun_where_it_stands() {
        let cam = Camera::phx050s(4);
        for tilt in [
            None,
            Some(Tilt {
                roll_deg: 6.0,
                pitch_deg: -4.0,
            }),
        ] {
            let scene = Scene {
                sun: SunAngles {
                    azimuth_deg: 150.0,
                    elevation_deg: 55.0,
                },
                heading_deg: 30.0,
                tilt: tilt.unwrap_or_default(),
                ..Scene::default()
            };
            let cfg = EngineConfig {
                sensor: cam.sensor,
                fov_deg: 88.0,
                ..EngineConfig::default()
            };
            let mut engine = Engine::new(cfg, None).unwrap();
            let img = render(&scene, &cam, 1).unwrap();
            let frame = img.as_frame().unwrap();
            let ctx = FrameContext {
                sun: Some(scene.sun),
                tilt,
                ..FrameContext::default()
            };
            let sol = engine.process(&frame, &ctx);
            assert!(sol.is_valid(), "{:?}", sol.error);
            let v = SkyView::capture(&engine, &frame, true, tilt).unwrap();
            assert!(v.width.max(v.height) <= MAX_CELLS);
            // The grid made once reads the same units into the same cells; a grid of another
            // unit table (a narrower FOV) is refused, not read out of place.
            let grid = ViewGrid::of(engine.geometry()).unwrap();
            assert_eq!(grid.size(), (v.width, v.height));
            let again = SkyView::capture_on(&grid, &engine, &frame, true, tilt).unwrap();
            let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&again.residual_deg), bits(&v.residual_deg));
            let narrow = Engine::new(
                EngineConfig {
                    fov_deg: 60.0,
                    ..engine.config().clone()
                },
                None,
            )
            .unwrap();
            let other = ViewGrid::of(narrow.geometry()).unwrap();
            assert!(other.units.len() < grid.units.len());
            assert!(SkyView::capture_on(&other, &engine, &frame, true, tilt).is_none());
            // The residual is the fit's: its typical size that of the fit's RMS (the median of
            // |x| is 0.67 σ for Gaussian noise), not larger, not zero.
            let mut r: Vec<f32> = v
                .residual_deg
                .iter()
                .filter(|x| x.is_finite())
                .map(|x| x.abs())
                .collect();
            r.sort_by(f32::total_cmp);
            assert!(r.len() > 2000, "{} residual cells", r.len());
            let median = r[r.len() / 2];
            let rms = sol.residual_rms_deg.unwrap() as f32;
            assert!(
                (0.4 * rms..rms).contains(&median),
                "median residual {median}°, fit RMS {rms}° (tilt {tilt:?})"
            );
            assert!(v.dop.iter().filter(|d| d.is_finite()).count() >= r.len());
            // The sun's mark is where the true sun projects (40° from the zenith: in view).
            let level = tilt.map_or(nalgebra::Matrix3::identity(), |t| {
                levelling_rotation(cam.sensor.mount_yaw_offset_deg, t)
            });
            let delta = (scene.sun.azimuth_deg - scene.heading_deg).to_radians();
            let s_c =
                level.transpose() * sun_direction(delta, scene.sun.elevation_deg.to_radians());
            let (u, w) = cam.sensor.lens.project(&s_c).unwrap();
            let (r0, c0) = (
                *engine.geometry().rows.iter().min().unwrap(),
                *engine.geometry().cols.iter().min().unwrap(),
            );
            let s = f64::from(v.stride);
            let want = (
                ((u - 0.5) / 2.0 - f64::from(c0) + 0.5) / s - 0.5,
                ((w - 0.5) / 2.0 - f64::from(r0) + 0.5) / s - 0.5,
            );
            match v.overlays.sun {
                Some(SunMark::InView(p)) => {
                    let off = (p.0 - want.0).hypot(p.1 - want.1);
                    assert!(off < 1.0, "sun at {p:?}, expected {want:?} (tilt {tilt:?})");
                }
                other => panic!("{other:?}"),
            }
            assert!(!v.overlays.meridian.is_empty());
            let images = v.render(360).unwrap();
            assert!(images.residual.is_some());
            assert!(images.aop.width() <= 360 && images.aop.height() <= 360);

            // Without this frame's fit: the measurement alone.
            let bare = SkyView::capture(&engine, &frame, false, tilt).unwrap();
            assert!(bare.residual_deg.iter().all(|x| x.is_nan()));
            assert!(bare.overlays.sun.is_none() && bare.overlays.meridian.is_empty());
            assert!(!bare.overlays.fov_circle.is_empty());
            let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&bare.aop_deg), bits(&v.aop_deg));
            assert!(bare.render(480).unwrap().residual.is_none());
        }
    }
}
