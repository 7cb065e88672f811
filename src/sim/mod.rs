//! Sky and sensor simulator: renders raw PHX050S-P mosaics of a polarized sky for a sun
//! position, a heading, roll and pitch, a lens and a sensor with the paper's error model,
//! shot and read noise, quantisation, saturation and opaque occluders, and optionally the sun
//! disc with its glare, blooming and a lens-flare ghost ([`SunDisc`]). Deterministic for a seed.

mod brightness;
pub mod clouds;
pub mod drive;
pub mod obstruction;
mod sun_disc;

pub use brightness::{cie_clear_sky, twilight_sky, SUN_GLARE_RADIUS_DEG};
pub use clouds::CloudField;
pub use drive::{Drive, DriveFrame, Stretch};
pub use obstruction::{Canopy, HorizonProfile, Surface};
pub use sun_disc::{FlareGhost, SunDisc, SUN_DISC_RADIUS_DEG};

use crate::calibration::{Calibration, ErrorBounds, UnitErrors, NOMINAL_ALPHA};
use crate::geometry::coordinates::{
    levelling_rotation, stereo, sun_direction, transfer_axial, Tilt, C64,
};
use crate::geometry::sun::SunAngles;
use crate::optics::Lens;
use crate::pixel::{PixelFormat, RawImage};
use crate::sensor::SensorGeometry;
use crate::sky::{AtmosParams, ModelField, ModelKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// The sky and the vehicle's attitude.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Where the sun stands (azimuth from true north, apparent elevation), degrees.
    pub sun: SunAngles,
    /// True heading of the vehicle's forward axis, degrees.
    pub heading_deg: f64,
    /// Roll and pitch.
    pub tilt: Tilt,
    /// The sky's polarization model.
    pub model: ModelKind,
    /// Its atmospheric parameters.
    pub atmos: AtmosParams,
    /// Largest degree of polarization of the sky.
    pub dop_max: f64,
    /// Clouds, a skyline and leaves overhead (default: none, a clear open sky).
    pub conditions: SkyConditions,
}

/// What stands between the camera and the clear sky, fixed in the world (default: nothing).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SkyConditions {
    /// A cloud layer.
    pub clouds: Option<CloudField>,
    /// The skyline of buildings or trees around the camera.
    pub horizon: Option<HorizonProfile>,
    /// Leaves overhead.
    pub canopy: Option<Canopy>,
}

impl SkyConditions {
    /// The obstruction's surface that blocks the world direction `d`, if one does.
    fn blocking(&self, d: &nalgebra::Vector3<f64>) -> Option<Surface> {
        if let Some(h) = self.horizon.as_ref().filter(|h| h.blocks(d)) {
            return Some(h.surface);
        }
        self.canopy
            .as_ref()
            .filter(|c| c.blocks(d))
            .map(|c| c.surface)
    }
}

/// The world direction (east, north, up) of a direction `d` of the levelled frame whose
/// image-up axis has the heading `up_heading_deg`.
fn world_direction(d: &nalgebra::Vector3<f64>, up_heading_deg: f64) -> nalgebra::Vector3<f64> {
    let (sh, ch) = up_heading_deg.to_radians().sin_cos();
    nalgebra::Vector3::new(-d.x * ch - d.y * sh, -d.y * ch + d.x * sh, d.z)
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            sun: SunAngles {
                azimuth_deg: 135.0,
                elevation_deg: 35.0,
            },
            heading_deg: 0.0,
            tilt: Tilt::default(),
            model: ModelKind::ImprovedBerry,
            atmos: AtmosParams {
                a: 0.2,
                k1: 1.2,
                k2: 0.9,
            },
            dop_max: 0.7,
            conditions: SkyConditions::default(),
        }
    }
}

/// Which per-unit sensor errors the simulated camera has.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum SensorErrors {
    /// An ideal sensor.
    #[default]
    Ideal,
    /// Uniformly random parameters within `bounds`, a deterministic function of seed and unit.
    Random {
        /// Seed of the sensor (not of the frame noise).
        seed: u64,
        /// Parameter bounds.
        bounds: ErrorBounds,
    },
    /// Given parameters (units not listed are nominal).
    Given(Calibration),
}

impl SensorErrors {
    /// The error parameters of unit (row, col).
    pub fn unit(&self, row: u32, col: u32) -> UnitErrors {
        match self {
            SensorErrors::Ideal => UnitErrors::NOMINAL,
            SensorErrors::Random { seed, bounds } => random_unit_errors(*seed, row, col, bounds),
            SensorErrors::Given(c) => c.get(row, col),
        }
    }
}

/// An opaque object in the view (a mast, an antenna, a roof edge): a cone around a direction
/// given in the camera frame by its zenith angle and image azimuth (atan2(v − cy, u − cx)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Occluder {
    /// Zenith angle of the centre, degrees.
    pub zenith_deg: f64,
    /// Image azimuth of the centre, degrees.
    pub azimuth_deg: f64,
    /// Angular radius, degrees.
    pub radius_deg: f64,
}

impl Occluder {
    fn contains(&self, d: &nalgebra::Vector3<f64>) -> bool {
        let (st, ct) = self.zenith_deg.to_radians().sin_cos();
        let (sa, ca) = self.azimuth_deg.to_radians().sin_cos();
        let c = nalgebra::Vector3::new(st * ca, st * sa, ct);
        d.dot(&c) >= self.radius_deg.to_radians().cos()
    }
}

/// The simulated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Sensor size, lens, mosaic and mount. [`render`] renders the full sensor (no readout:
    /// [`read_out`] reads a region of interest or a mirrored image out of it).
    pub sensor: SensorGeometry,
    /// Output pixel format (bit depth).
    pub format: PixelFormat,
    /// Unpolarized-equivalent intensity of the zenith sky, full scale.
    pub exposure: f64,
    /// Full-well capacity in electrons (sets the shot noise); 0 disables shot noise.
    pub full_well_e: f64,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
    /// Per-unit sensor errors.
    pub errors: SensorErrors,
    /// Opaque occluders.
    pub occluders: Vec<Occluder>,
    /// Radiance of the occluders relative to the clear zenith (0: black; a roof bar or an
    /// antenna lit by the sky reflects some of it, unpolarized).
    pub occluder_radiance: f64,
    /// Zenith angle beyond which the lens sees nothing (half the lens's field), degrees.
    pub lens_limit_deg: f64,
    /// Render only units within this zenith angle of the optical axis (speed; the rest stays
    /// black), degrees.
    pub render_limit_deg: f64,
    /// The sun as a lens shows it: the disc with glare, blooming and a flare ghost. None: the
    /// older saturated circumsolar sky (see [`SunDisc`]), which the engine rejects as a disc.
    pub sun_disc: Option<SunDisc>,
}

impl Camera {
    /// The PHX050S-P with the default fisheye, scaled down by an integer `factor` (1 = full
    /// resolution), 8-bit, ideal sensor with IMX250-like noise.
    pub fn phx050s(factor: u32) -> Self {
        let factor = factor.max(1);
        let full = Lens::default_phx050s_fe185();
        let width = 2448 / factor / 2 * 2;
        let height = 2048 / factor / 2 * 2;
        Self {
            sensor: SensorGeometry {
                width,
                height,
                lens: scale_lens(&full, factor),
                ..SensorGeometry::default()
            },
            format: PixelFormat::Mono8,
            exposure: 0.4,
            full_well_e: 10_500.0,
            read_noise_e: 2.5,
            errors: SensorErrors::Ideal,
            occluders: Vec::new(),
            occluder_radiance: 0.0,
            lens_limit_deg: 92.5,
            render_limit_deg: 92.5,
            sun_disc: None,
        }
    }
}

/// A lens's intrinsics for the sensor binned down by an integer `factor` (pixel centres at
/// integer coordinates: x ↦ (x + 0.5)/factor − 0.5).
pub fn scale_lens(lens: &Lens, factor: u32) -> Lens {
    let s = f64::from(factor.max(1));
    let c = |x: f64| (x + 0.5) / s - 0.5;
    match *lens {
        Lens::Equidistant { f, cx, cy } => Lens::Equidistant {
            f: f / s,
            cx: c(cx),
            cy: c(cy),
        },
        Lens::Fisheye { fx, fy, cx, cy, k } => Lens::Fisheye {
            fx: fx / s,
            fy: fy / s,
            cx: c(cx),
            cy: c(cy),
            k,
        },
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
        } => Lens::Pinhole {
            fx: fx / s,
            fy: fy / s,
            cx: c(cx),
            cy: c(cy),
            k1,
            k2,
            p1,
            p2,
            k3,
        },
    }
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Sensor size unusable.
    #[error("simulated sensor {width}×{height}: width and height must be even and nonzero")]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// Scene values unusable.
    #[error("simulated scene: {0}")]
    Scene(String),
    /// A camera with a readout: the simulator renders the full sensor.
    #[error(
        "the simulator renders the full sensor; read a region of interest or a mirrored image \
         out of it with sim::read_out"
    )]
    Readout,
    /// Pixel packing failed.
    #[error(transparent)]
    Pixel(#[from] crate::pixel::PixelError),
}

/// Deterministic per-unit sensor errors uniformly inside `bounds` (SplitMix64 of seed, row, col).
pub fn random_unit_errors(seed: u64, row: u32, col: u32, bounds: &ErrorBounds) -> UnitErrors {
    let mut state =
        seed ^ (u64::from(row) << 32 | u64::from(col)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut uni = |(lo, hi): (f64, f64)| lo + (hi - lo) * next();
    let mut e = UnitErrors::NOMINAL;
    for (k, nominal) in NOMINAL_ALPHA.iter().enumerate() {
        e.lambda[k] = uni(bounds.lambda);
        e.delta[k] = uni(bounds.delta);
        e.beta[k] = uni(bounds.beta);
        e.eta[k] = uni(bounds.eta);
        e.alpha[k] = nominal + uni((-bounds.alpha_dev, bounds.alpha_dev));
    }
    e
}

/// Ground truth of a rendered frame, as seen by the solver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// True heading, degrees.
    pub heading_deg: f64,
    /// Sun azimuth, degrees.
    pub sun_azimuth_deg: f64,
    /// Sun elevation, degrees.
    pub sun_elevation_deg: f64,
    /// Sun bearing from forward, degrees [0, 360).
    pub sun_bearing_deg: f64,
    /// Roll, degrees.
    pub roll_deg: f64,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// A of the sky.
    #[serde(rename = "A")]
    pub a: f64,
    /// k1 of the sky.
    pub k1: f64,
    /// k2 of the sky.
    pub k2: f64,
}

impl Truth {
    /// The truth of a scene.
    pub fn of(scene: &Scene) -> Self {
        Self {
            heading_deg: crate::geometry::angles::wrap_360(scene.heading_deg),
            sun_azimuth_deg: scene.sun.azimuth_deg,
            sun_elevation_deg: scene.sun.elevation_deg,
            sun_bearing_deg: crate::geometry::angles::wrap_360(
                scene.sun.azimuth_deg - scene.heading_deg,
            ),
            roll_deg: scene.tilt.roll_deg,
            pitch_deg: scene.tilt.pitch_deg,
            a: scene.atmos.a,
            k1: scene.atmos.k1,
            k2: scene.atmos.k2,
        }
    }
}

/// Renders one raw frame. `noise_seed` seeds the shot and read noise of this frame.
pub fn render(scene: &Scene, cam: &Camera, noise_seed: u64) -> Result<RawImage, SimError> {
    if cam.sensor.readout.is_some() {
        return Err(SimError::Readout);
    }
    if cam.sensor.width == 0
        || cam.sensor.height == 0
        || !cam.sensor.width.is_multiple_of(2)
        || !cam.sensor.height.is_multiple_of(2)
    {
        return Err(SimError::Size {
            width: cam.sensor.width,
            height: cam.sensor.height,
        });
    }
    if !(0.0..=1.0).contains(&scene.dop_max)
        || !scene.sun.elevation_deg.is_finite()
        || !scene.heading_deg.is_finite()
    {
        return Err(SimError::Scene(format!(
            "dop_max {} must be in [0, 1] and sun and heading finite",
            scene.dop_max
        )));
    }
    let max = f64::from(cam.format.max_value());
    let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
    // Camera → levelled frame; the levelled frame's image-up axis has heading H − yaw offset.
    let r = levelling_rotation(cam.sensor.mount_yaw_offset_deg, scene.tilt);
    let rt = r.transpose();
    let up_heading = scene.heading_deg - cam.sensor.mount_yaw_offset_deg;
    let s_l = sun_direction(
        (scene.sun.azimuth_deg - up_heading).to_radians(),
        scene.sun.elevation_deg.to_radians(),
    );
    let field = ModelField::from_direction(scene.model, &s_l, scene.atmos);
    let cond = &scene.conditions;
    let sun_world = world_direction(&s_l, up_heading);
    let twilight = scene.sun.elevation_deg < 0.0;
    // The disc shows above the horizon, outside the skyline and leaves, dimmed by cloud.
    let sun_transmittance = if twilight || cond.blocking(&sun_world).is_some() {
        0.0
    } else {
        cond.clouds
            .as_ref()
            .map_or(1.0, |c| (-c.optical_depth_at(&sun_world)).exp())
    };
    let (cx, cy) = cam.sensor.lens.principal_point();
    let sun_cos = SUN_GLARE_RADIUS_DEG.to_radians().cos();
    let lens_cos = cam.lens_limit_deg.to_radians().cos();
    let render_cos = cam
        .render_limit_deg
        .min(cam.lens_limit_deg)
        .to_radians()
        .cos();
    let e_per_fs = cam.full_well_e;
    let read_fs = if e_per_fs > 0.0 {
        cam.read_noise_e / e_per_fs
    } else {
        0.0
    };
    let inv_sign = 1.0 / cam.sensor.layout.e_vector_sign;
    let symmetric = cam.sensor.lens.is_rotationally_symmetric();

    let (w, h) = (cam.sensor.width as usize, cam.sensor.height as usize);
    let mut px = vec![0u16; w * h];
    // The sun's image and the lens's scale at its centre (pixels per radian), for the disc's
    // blooming and ghost.
    let sun_px = cam.sensor.lens.project(&(rt * s_l));
    let scale = cam
        .sensor
        .lens
        .unproject(cx, cy)
        .ok()
        .and_then(|_| {
            let t = 1e-3f64;
            let (u, v) = cam
                .sensor
                .lens
                .project(&nalgebra::Vector3::new(t.sin(), 0.0, t.cos()))?;
            Some((u - cx).hypot(v - cy) / t)
        })
        .unwrap_or(0.0);
    let ghost = cam.sun_disc.and_then(|sd| sd.ghost).zip(sun_px);
    let ghost_at = |u: f64, v: f64| -> f64 {
        match ghost {
            Some((g, (su, sv))) => {
                let (gu, gv) = (2.0 * cx - su, 2.0 * cy - sv);
                let r = g.radius_deg.to_radians() * scale;
                if (u - gu).hypot(v - gv) <= r {
                    g.intensity
                } else {
                    0.0
                }
            }
            None => 0.0,
        }
    };
    // With the sun disc, the linear values first (for the blooming), the noise after.
    let mut lin = cam.sun_disc.map(|_| vec![f64::NAN; w * h]);
    let noise = |v: f64, rng: &mut ChaCha8Rng| -> u16 {
        let mut x = v.max(0.0);
        if e_per_fs > 0.0 {
            let shot: f64 = StandardNormal.sample(rng);
            let read: f64 = StandardNormal.sample(rng);
            x += shot * (x / e_per_fs).sqrt() + read * read_fs;
        }
        (x * max).round().clamp(0.0, max) as u16
    };
    // The sky one raw pixel sees: its intensity, DOP and polarizer-frame E-vector angle, or
    // None where the lens sees nothing. `occluded` where an opaque occluder blocks it.
    let sky_at = |u: f64, v: f64| -> Option<(f64, f64, f64, bool)> {
        let d = cam.sensor.lens.unproject(u, v).ok()?;
        if d.z < render_cos || d.z < lens_cos {
            return None;
        }
        if cam.occluders.iter().any(|o| o.contains(&d)) {
            if cam.occluder_radiance > 0.0 {
                return Some((cam.exposure * cam.occluder_radiance, 0.0, 0.0, false));
            }
            return Some((0.0, 0.0, 0.0, true));
        }
        let d_l = r * d;
        let gamma_cos = d_l.dot(&s_l);
        let zenith_cos = d_l.z;
        let d_w = world_direction(&d_l, up_heading);
        if let Some(surface) = cond.blocking(&d_w) {
            let psi = obstruction_angle(&d_w);
            return Some((cam.exposure * surface.radiance, surface.dop, psi, false));
        }
        let mut intensity = cam.exposure
            * if twilight {
                twilight_sky(zenith_cos, gamma_cos, scene.sun.elevation_deg.to_radians())
            } else {
                cie_clear_sky(zenith_cos, gamma_cos, s_l.z)
            };
        let tau = cond
            .clouds
            .as_ref()
            .map_or(0.0, |c| c.optical_depth_at(&d_w));
        if cam.sun_disc.is_none() && gamma_cos >= sun_cos && sun_transmittance > 0.05 {
            intensity = 1e3 * sun_transmittance;
        }
        let (dop, psi_pol) = match stereo(&d_l) {
            Some(z_l) => {
                let wfield = field.at(&d_l, z_l);
                let dop = (wfield.norm() * scene.dop_max).clamp(0.0, 1.0);
                let m_l = if wfield.norm() > 0.0 {
                    wfield / wfield.norm()
                } else {
                    C64::new(1.0, 0.0)
                };
                // Back into the camera's ζ-plane, then to image angles.
                let m_c = match transfer_axial(&rt, &d_l, m_l) {
                    Some((_, m)) => m,
                    None => m_l,
                };
                let mut psi_zeta = 0.5 * m_c.arg();
                if !symmetric {
                    if let Some(zc) = stereo(&d) {
                        let img_az = (v - cy).atan2(u - cx);
                        psi_zeta -= zc.arg() - img_az;
                    }
                }
                (dop, psi_zeta * inv_sign)
            }
            None => (0.0, 0.0),
        };
        let (mut intensity, mut dop, mut psi_pol) = (intensity, dop, psi_pol);
        if tau > 0.0 {
            if let Some(c) = &cond.clouds {
                let gamma = gamma_cos.clamp(-1.0, 1.0).acos();
                let own = (
                    cam.exposure * clouds::cloud_radiance(gamma),
                    c.cloud_dop,
                    c.own_angle(&d_w),
                );
                (intensity, dop, psi_pol) =
                    clouds::mix((intensity, dop, psi_pol), (-tau).exp(), own);
            }
        }
        // The disc, its glare and its ghost arise in the lens, over whatever the direction
        // shows, as bright as the sun that reaches the lens through cloud.
        if let Some(sd) = &cam.sun_disc {
            if sun_transmittance > 0.0 {
                let (i, d) = sd.light(intensity, dop, gamma_cos, sun_transmittance);
                (intensity, dop) = (i + sun_transmittance * ghost_at(u, v), d);
            }
        }
        Some((intensity, dop, psi_pol, false))
    };
    for row in 0..cam.sensor.height / 2 {
        for col in 0..cam.sensor.width / 2 {
            // Every pixel at its own view direction: the unit's four polarizers see four
            // slightly different directions, as on the real sensor.
            let (x0, y0) = (2 * col as usize, 2 * row as usize);
            if sky_at(2.0 * f64::from(col) + 0.5, 2.0 * f64::from(row) + 0.5).is_none() {
                continue;
            }
            let errors = cam.errors.unit(row, col);
            for (p, (dy, dx)) in [(0usize, 0usize), (0, 1), (1, 0), (1, 1)]
                .into_iter()
                .enumerate()
            {
                let (u, v) = ((x0 + dx) as f64, (y0 + dy) as f64);
                let Some((intensity, dop, psi_pol, occluded)) = sky_at(u, v) else {
                    continue;
                };
                let channels = if occluded {
                    // Opaque and unlit: only the sensor's own offset and noise remain.
                    errors.response(0.0, 0.0, 0.0)
                } else {
                    errors.response(intensity, dop, psi_pol)
                };
                let value = cam.sensor.layout.to_positions(channels)[p];
                let i = (y0 + dy) * w + x0 + dx;
                match lin.as_mut() {
                    Some(l) => l[i] = value,
                    None => px[i] = noise(value, &mut rng),
                }
            }
        }
    }
    if let (Some(l), Some(sd)) = (lin.as_mut(), cam.sun_disc.as_ref()) {
        if let Some(at) = sun_px {
            sd.bloom(l, w, h, at, 12f64.to_radians() * scale);
        }
        for row in 0..h / 2 {
            for col in 0..w / 2 {
                for (dy, dx) in [(0usize, 0usize), (0, 1), (1, 0), (1, 1)] {
                    let i = (2 * row + dy) * w + 2 * col + dx;
                    if !l[i].is_nan() {
                        px[i] = noise(l[i], &mut rng);
                    }
                }
            }
        }
    }
    Ok(RawImage::from_u16(
        cam.sensor.width,
        cam.sensor.height,
        cam.format,
        &px,
    )?)
}

/// The E-vector angle of an obstruction's reflected light at the world direction `d`,
/// turning slowly over the surface, radians.
fn obstruction_angle(d: &nalgebra::Vector3<f64>) -> f64 {
    let (x, y) = clouds::layer_coordinates(d, 15.0, [0.0; 2]);
    std::f64::consts::PI * clouds::fbm(0x0B57, x, y, 2)
}

/// The true calibration of a simulated camera for the units within `fov_deg` (for loading into
/// the engine or comparing with a field calibration).
pub fn true_calibration(
    cam: &Camera,
    fov_deg: f64,
) -> Result<Calibration, crate::optics::OpticsError> {
    let table = crate::optics::UnitTable::build(
        &cam.sensor.lens,
        cam.sensor.width,
        cam.sensor.height,
        fov_deg,
    )?;
    let mut cal = Calibration::default();
    for ray in &table.rays {
        cal.units
            .insert((ray.row, ray.col), cam.errors.unit(ray.row, ray.col));
    }
    Ok(cal)
}

#[cfg(test)]
mod tests;

/// A camera's readout of a full-sensor image: mirrored as `readout` says, then the
/// `width`×`height` region of interest at its offsets taken from the mirrored image (the
/// GenICam SFNC order), written into `out` (which must hold exactly that frame). Packed 12-bit
/// formats can be cropped but not mirrored here.
pub fn read_out_into(
    img: &RawImage,
    readout: &crate::measure::Readout,
    width: u32,
    height: u32,
    out: &mut [u8],
) -> Result<(), SimError> {
    let r = readout;
    let bad = |what: String| Err(SimError::Scene(what));
    if (img.width, img.height) != (r.sensor_width, r.sensor_height) {
        return bad(format!(
            "readout of a {}×{} sensor from a {}×{} image",
            r.sensor_width, r.sensor_height, img.width, img.height
        ));
    }
    if r.offset_x + width > img.width || r.offset_y + height > img.height {
        return bad(format!(
            "ROI {width}×{height}+{}+{} outside the {}×{} sensor",
            r.offset_x, r.offset_y, img.width, img.height
        ));
    }
    let f = img.format;
    let row_in = f.buffer_len(img.width, 1)?;
    let row_out = f.buffer_len(width, 1)?;
    if out.len() != row_out * height as usize || img.data.len() < row_in * img.height as usize {
        return bad(format!(
            "readout buffer of {} bytes for a {width}×{height} {} frame",
            out.len(),
            f.name()
        ));
    }
    let bpp = match f {
        PixelFormat::Mono8 => 1,
        PixelFormat::Mono12 | PixelFormat::Mono16 => 2,
        PixelFormat::Mono12p | PixelFormat::Mono12Packed if !r.reverse_x => 0,
        _ => return bad(format!("mirroring a packed {} image", f.name())),
    };
    let skip = f.buffer_len(r.offset_x, 1)?;
    for y in 0..height as usize {
        let fy = r.offset_y as usize + y;
        let sy = if r.reverse_y {
            img.height as usize - 1 - fy
        } else {
            fy
        };
        let src = &img.data[sy * row_in..(sy + 1) * row_in];
        let dst = &mut out[y * row_out..(y + 1) * row_out];
        if !r.reverse_x {
            dst.copy_from_slice(&src[skip..skip + row_out]);
            continue;
        }
        // Mirrored: delivered column x is sensor column W − 1 − (offset_x + x).
        let w = img.width as usize;
        for x in 0..width as usize {
            let sx = w - 1 - (r.offset_x as usize + x);
            dst[x * bpp..(x + 1) * bpp].copy_from_slice(&src[sx * bpp..(sx + 1) * bpp]);
        }
    }
    Ok(())
}

/// [`read_out_into`] into a new image.
pub fn read_out(
    img: &RawImage,
    readout: &crate::measure::Readout,
    width: u32,
    height: u32,
) -> Result<RawImage, SimError> {
    let mut data = vec![0u8; img.format.buffer_len(width, height)?];
    read_out_into(img, readout, width, height, &mut data)?;
    Ok(RawImage {
        width,
        height,
        format: img.format,
        data,
    })
}
