//! From a raw mosaic to measured polarization: per polarization unit inside the FOV, the four
//! channels are read, corrected with the unit's calibration, turned into Stokes parameters and
//! tested (saturated, dark, weakly polarized). The survivors become the fit's input: their
//! stereographic coordinate and measured doubled E-vector angle in the camera's ζ-plane.

use crate::calibration::Calibration;
use crate::frames::{levelling_rotation, stereo, transfer_axial, Tilt, C64};
use crate::optics::{Lens, UnitTable};
use crate::pixel::{RawFrame, UnitReader, UnitVisitor};
use crate::solver::FitData;
use crate::stokes::MosaicLayout;
use nalgebra::Vector3;

/// Why a unit inside the FOV was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Rejections {
    /// A channel at the sensor's maximum code.
    pub saturated: usize,
    /// Intensity below the dark floor (night, lens cap, an opaque occluder).
    pub dark: usize,
    /// Degree of polarization below the floor (cloud, haze, an occluder, a neutral point).
    pub low_dop: usize,
}

impl Rejections {
    /// Total rejected units.
    pub fn total(&self) -> usize {
        self.saturated + self.dark + self.low_dop
    }
}

/// Thresholds of the unit tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitFilter {
    /// Smallest usable degree of polarization.
    pub dop_floor: f64,
    /// Smallest usable intensity s0, full scale.
    pub dark_floor: f64,
}

impl Default for UnitFilter {
    fn default() -> Self {
        Self {
            dop_floor: 0.02,
            dark_floor: 0.01,
        }
    }
}

/// How a delivered frame maps onto the full sensor: a camera's region of interest and its
/// ReverseX / ReverseY readout mirroring. As in the GenICam SFNC, the image is mirrored first
/// and the ROI then taken from the mirrored image. The lens intrinsics and the calibration
/// refer to the unmirrored full sensor; the frame's pixels are read through this map, so that
/// every unit keeps its true view direction and its polarizers their physical angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Readout {
    /// Full sensor width, raw pixels.
    pub sensor_width: u32,
    /// Full sensor height, raw pixels.
    pub sensor_height: u32,
    /// ROI column offset in the (mirrored) full image, raw pixels, even.
    pub offset_x: u32,
    /// ROI row offset in the (mirrored) full image, raw pixels, even.
    pub offset_y: u32,
    /// The readout is mirrored left to right.
    pub reverse_x: bool,
    /// The readout is mirrored top to bottom.
    pub reverse_y: bool,
}

impl Readout {
    /// The full, unmirrored sensor of `width`×`height`.
    pub fn full(width: u32, height: u32) -> Self {
        Self {
            sensor_width: width,
            sensor_height: height,
            offset_x: 0,
            offset_y: 0,
            reverse_x: false,
            reverse_y: false,
        }
    }

    /// Where sensor unit (row, col) lands in a delivered frame of `width`×`height` raw pixels,
    /// if it lands inside it.
    pub fn delivered_unit(
        &self,
        row: u32,
        col: u32,
        width: u32,
        height: u32,
    ) -> Option<(u32, u32)> {
        let (ur, uc) = (self.sensor_height / 2, self.sensor_width / 2);
        if row >= ur || col >= uc {
            return None;
        }
        let fr = if self.reverse_y { ur - 1 - row } else { row };
        let fc = if self.reverse_x { uc - 1 - col } else { col };
        let r = fr.checked_sub(self.offset_y / 2)?;
        let c = fc.checked_sub(self.offset_x / 2)?;
        (r < height / 2 && c < width / 2).then_some((r, c))
    }

    /// Whether the readout mirrors the image.
    pub fn is_mirrored(&self) -> bool {
        self.reverse_x || self.reverse_y
    }
}

/// Geometry and calibration of every unit in the FOV, built once at start-up.
#[derive(Debug, Clone)]
pub struct UnitGeometry {
    /// Sensor width in raw pixels.
    pub width: u32,
    /// Sensor height in raw pixels.
    pub height: u32,
    /// The lens.
    pub lens: Lens,
    /// Full FOV angle, degrees.
    pub fov_deg: f64,
    /// Unit rows.
    pub rows: Vec<u32>,
    /// Unit columns.
    pub cols: Vec<u32>,
    /// View directions in the camera frame.
    pub dirs: Vec<Vector3<f64>>,
    /// ζ in the camera frame.
    pub zeta: Vec<C64>,
    /// Per unit e^{2i·(arg ζ − image azimuth)}: the turn from image angles to ζ-plane angles
    /// (None for a rotationally symmetric lens, where it is 1).
    pub image_to_zeta: Option<Vec<C64>>,
    /// Folded per-unit corrections [F (row-major 3×4), g] (None: ideal sensor).
    pub correction: Option<Vec<[f32; 15]>>,
}

/// Errors of building the unit geometry.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// The lens or FOV is unusable.
    #[error(transparent)]
    Optics(#[from] crate::optics::OpticsError),
    /// A unit looks at the nadir.
    #[error(
        "unit ({row}, {col}) looks straight down the optical axis's opposite; the FOV is too wide"
    )]
    Nadir {
        /// Unit row.
        row: u32,
        /// Unit column.
        col: u32,
    },
    /// A calibrated unit's correction is singular.
    #[error("calibration of unit ({row}, {col}) has a singular polarizer matrix")]
    Singular {
        /// Unit row.
        row: u32,
        /// Unit column.
        col: u32,
    },
}

impl UnitGeometry {
    /// Builds the unit table for a sensor of `width`×`height` raw pixels.
    pub fn build(
        lens: &Lens,
        width: u32,
        height: u32,
        fov_deg: f64,
        calibration: Option<&Calibration>,
    ) -> Result<Self, GeometryError> {
        Self::build_with_readout(lens, width, height, fov_deg, calibration, None)
    }

    /// Builds the unit table for frames of `width`×`height` raw pixels read out of the full
    /// sensor through `readout` (None: the frame is the full sensor). `lens` and
    /// `calibration` refer to the full sensor; `rows` and `cols` address the delivered frame.
    pub fn build_with_readout(
        lens: &Lens,
        width: u32,
        height: u32,
        fov_deg: f64,
        calibration: Option<&Calibration>,
        readout: Option<&Readout>,
    ) -> Result<Self, GeometryError> {
        let (tw, th) = readout
            .map(|r| (r.sensor_width, r.sensor_height))
            .unwrap_or((width, height));
        let table = UnitTable::build(lens, tw, th, fov_deg)?;
        let n = table.rays.len();
        let mut g = Self {
            width,
            height,
            lens: *lens,
            fov_deg,
            rows: Vec::with_capacity(n),
            cols: Vec::with_capacity(n),
            dirs: Vec::with_capacity(n),
            zeta: Vec::with_capacity(n),
            image_to_zeta: (!lens.is_rotationally_symmetric()).then(|| Vec::with_capacity(n)),
            correction: calibration.map(|_| Vec::with_capacity(n)),
        };
        for ray in &table.rays {
            let (row, col) = match readout {
                None => (ray.row, ray.col),
                Some(r) => match r.delivered_unit(ray.row, ray.col, width, height) {
                    Some(rc) => rc,
                    // Outside the region of interest.
                    None => continue,
                },
            };
            let z = stereo(&ray.dir).ok_or(GeometryError::Nadir {
                row: ray.row,
                col: ray.col,
            })?;
            g.rows.push(row);
            g.cols.push(col);
            g.dirs.push(ray.dir);
            g.zeta.push(z);
            if let Some(t) = g.image_to_zeta.as_mut() {
                t.push(C64::from_polar(1.0, 2.0 * (z.arg() - ray.image_azimuth)));
            }
            if let (Some(cal), Some(c)) = (calibration, g.correction.as_mut()) {
                let f = cal
                    .get(ray.row, ray.col)
                    .fold()
                    .ok_or(GeometryError::Singular {
                        row: ray.row,
                        col: ray.col,
                    })?;
                let mut packed = [0f32; 15];
                for r in 0..3 {
                    for k in 0..4 {
                        packed[4 * r + k] = f.f[(r, k)] as f32;
                    }
                    packed[12 + r] = f.g[r] as f32;
                }
                c.push(packed);
            }
        }
        Ok(g)
    }

    /// Number of units in the FOV.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when no unit is in the FOV.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// Per-frame measurement buffers, allocated once and reused.
#[derive(Debug, Clone, Default)]
pub struct Measurement {
    /// Fit input: used units.
    pub fit: FitData,
    /// Brightness samples (every unit that is not dark): x, y of ζ in the fit frame and s0.
    pub bright_x: Vec<f64>,
    /// See `bright_x`.
    pub bright_y: Vec<f64>,
    /// See `bright_x`.
    pub bright_s0: Vec<f64>,
    /// Why units were rejected.
    pub rejected: Rejections,
}

impl Measurement {
    /// Buffers for `n` units.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            fit: FitData::with_capacity(n),
            bright_x: Vec::with_capacity(n),
            bright_y: Vec::with_capacity(n),
            bright_s0: Vec::with_capacity(n),
            rejected: Rejections::default(),
        }
    }

    fn clear(&mut self) {
        self.fit.clear();
        self.bright_x.clear();
        self.bright_y.clear();
        self.bright_s0.clear();
        self.rejected = Rejections::default();
    }
}

/// Measures every unit of `geom` in `frame` into `out` (camera frame). The frame must have the
/// geometry's size; the caller checks.
pub fn measure(
    frame: &RawFrame<'_>,
    geom: &UnitGeometry,
    layout: &MosaicLayout,
    filter: &UnitFilter,
    out: &mut Measurement,
) {
    out.clear();
    let max = frame.format().max_value();
    // Position of each channel [0°, 45°, 90°, 135°] within the block.
    let mut position_of = [0usize; 4];
    for (p, &c) in layout.channel_of_position.iter().enumerate() {
        position_of[c] = p;
    }
    frame.dispatch(MeasureUnits {
        geom,
        position_of,
        sign: layout.e_vector_sign,
        filter,
        max,
        out,
    });
}

/// The per-frame loop, monomorphized per pixel format.
struct MeasureUnits<'a> {
    geom: &'a UnitGeometry,
    position_of: [usize; 4],
    sign: f64,
    filter: &'a UnitFilter,
    max: u16,
    out: &'a mut Measurement,
}

impl UnitVisitor for MeasureUnits<'_> {
    type Output = ();

    fn visit<R: UnitReader>(self, reader: R) {
        let Self {
            geom,
            position_of: [p0, p45, p90, p135],
            sign,
            filter,
            max,
            out,
        } = self;
        let scale = 1.0 / f64::from(max);
        let dark = filter.dark_floor;
        let floor2 = filter.dop_floor * filter.dop_floor;
        let n = geom.len();
        let rows = &geom.rows[..n];
        let cols = &geom.cols[..n];
        let zeta = &geom.zeta[..n];
        for i in 0..n {
            let q = reader.unit(rows[i], cols[i]);
            let saturated = q[0].max(q[1]).max(q[2].max(q[3])) >= max;
            let (c0, c45, c90, c135) = (
                f64::from(q[p0]) * scale,
                f64::from(q[p45]) * scale,
                f64::from(q[p90]) * scale,
                f64::from(q[p135]) * scale,
            );
            let (s0, s1, s2) = match &geom.correction {
                None => (0.5 * (c0 + c45 + c90 + c135), c0 - c90, c45 - c135),
                Some(c) => {
                    let f = &c[i];
                    let row = |r: usize| {
                        f64::from(f[4 * r]) * c0
                            + f64::from(f[4 * r + 1]) * c45
                            + f64::from(f[4 * r + 2]) * c90
                            + f64::from(f[4 * r + 3]) * c135
                            + f64::from(f[12 + r])
                    };
                    (row(0), row(1), row(2))
                }
            };
            if s0 < dark {
                out.rejected.dark += 1;
                continue;
            }
            let z = zeta[i];
            out.bright_x.push(z.re);
            out.bright_y.push(z.im);
            out.bright_s0.push(s0);
            if saturated {
                out.rejected.saturated += 1;
                continue;
            }
            let pol2 = s1 * s1 + s2 * s2;
            if pol2 < floor2 * s0 * s0 || pol2 <= 0.0 {
                out.rejected.low_dop += 1;
                continue;
            }
            let inv = 1.0 / pol2.sqrt();
            let mut m = C64::new(s1 * inv, sign * s2 * inv);
            if let Some(t) = &geom.image_to_zeta {
                m *= t[i];
            }
            out.fit.push(z.re, z.im, m.re, m.im);
        }
    }
}

/// Rotates a measurement from the camera frame into the levelled frame (DESIGN.md §7): every
/// unit's view direction and measured E-vector (as a 3-D tangent vector), and the brightness
/// samples' positions. Units that would land at the nadir are dropped.
pub fn level(out: &mut Measurement, mount_yaw_offset_deg: f64, tilt: Tilt) {
    let r = levelling_rotation(mount_yaw_offset_deg, tilt);
    let n = out.fit.len();
    let mut kept = 0;
    for i in 0..n {
        let z = C64::new(out.fit.x[i], out.fit.y[i]);
        let d = crate::frames::inverse_stereo(z);
        let m = C64::new(out.fit.mre[i], out.fit.mim[i]);
        if let Some((d2, m2)) = transfer_axial(&r, &d, m) {
            if let Some(z2) = stereo(&d2) {
                out.fit.x[kept] = z2.re;
                out.fit.y[kept] = z2.im;
                out.fit.mre[kept] = m2.re;
                out.fit.mim[kept] = m2.im;
                kept += 1;
            }
        }
    }
    out.fit.x.truncate(kept);
    out.fit.y.truncate(kept);
    out.fit.mre.truncate(kept);
    out.fit.mim.truncate(kept);
    for i in 0..out.bright_x.len() {
        let d = crate::frames::inverse_stereo(C64::new(out.bright_x[i], out.bright_y[i]));
        if let Some(z2) = stereo(&(r * d)) {
            out.bright_x[i] = z2.re;
            out.bright_y[i] = z2.im;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pixel::{PixelFormat, RawImage};
    use crate::stokes::AngleDirection;

    /// A 64×48 mosaic whose every unit carries light of DOP 0.4 at polarizer angle ψ_pol(col),
    /// except for a saturated unit, a dark unit and an unpolarized unit.
    fn mosaic(format: PixelFormat, layout: &MosaicLayout) -> (RawImage, Vec<f64>) {
        let (w, h) = (64u32, 48u32);
        let max = f64::from(format.max_value());
        let mut px = vec![0u16; (w * h) as usize];
        let mut psis = Vec::new();
        for r in 0..h / 2 {
            for c in 0..w / 2 {
                let psi = (f64::from(c) * 5.5 - 80.0).to_radians();
                psis.push(psi);
                let (i, d) = match (r, c) {
                    (3, 4) => (3.0, 0.4),   // saturates
                    (5, 6) => (0.004, 0.4), // dark
                    (7, 8) => (0.6, 0.0),   // unpolarized
                    _ => (0.6, 0.4),
                };
                let ch = [0.0f64, 45.0, 90.0, 135.0]
                    .map(|a| 0.5 * i * (1.0 + d * (2.0 * (psi - a.to_radians())).cos()));
                let q = layout.to_positions(ch.map(|v| (v * max).round().min(max) as u16));
                let (x, y) = (2 * c as usize, 2 * r as usize);
                px[y * w as usize + x] = q[0];
                px[y * w as usize + x + 1] = q[1];
                px[(y + 1) * w as usize + x] = q[2];
                px[(y + 1) * w as usize + x + 1] = q[3];
            }
        }
        (RawImage::from_u16(w, h, format, &px).unwrap(), psis)
    }

    #[test]
    fn every_format_and_layout_measures_the_known_polarization() {
        let lens = Lens::Equidistant {
            f: 40.0,
            cx: 31.5,
            cy: 23.5,
        };
        let geom = UnitGeometry::build(&lens, 64, 48, 179.0, None).unwrap();
        assert_eq!(geom.len(), 32 * 24);
        for format in [
            PixelFormat::Mono8,
            PixelFormat::Mono12,
            PixelFormat::Mono12p,
            PixelFormat::Mono12Packed,
            PixelFormat::Mono16,
        ] {
            for (dir, rx, ry) in [
                (AngleDirection::CounterClockwise, false, false),
                (AngleDirection::CounterClockwise, true, false),
                (AngleDirection::Clockwise, false, true),
            ] {
                let layout = MosaicLayout::new(dir, rx, ry);
                let (img, psis) = mosaic(format, &layout);
                let frame = img.as_frame().unwrap();
                let mut m = Measurement::with_capacity(geom.len());
                measure(&frame, &geom, &layout, &UnitFilter::default(), &mut m);
                assert_eq!(
                    m.rejected,
                    Rejections {
                        saturated: 1,
                        dark: 1,
                        low_dop: 1
                    },
                    "{format:?}"
                );
                assert_eq!(m.fit.len(), geom.len() - 3);
                // The used units in order; their measured ψ_C = sign·ψ_pol.
                let tol = if format == PixelFormat::Mono8 {
                    1.5
                } else {
                    0.05
                };
                let mut k = 0;
                for i in 0..geom.len() {
                    let (r, c) = (geom.rows[i], geom.cols[i]);
                    if [(3, 4), (5, 6), (7, 8)].contains(&(r, c)) {
                        continue;
                    }
                    let got = 0.5 * m.fit.mim[k].atan2(m.fit.mre[k]);
                    let want = layout.e_vector_sign * psis[(r * 32 + c) as usize];
                    let err = crate::angles::wrap_axial(got - want).to_degrees();
                    assert!(
                        err.abs() < tol,
                        "{format:?} {dir:?} unit ({r}, {c}): {err}°"
                    );
                    k += 1;
                }
            }
        }
    }
}
