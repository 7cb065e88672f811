//! The polarization-unit ray table: the view direction of every 2×2
//! polarizer unit whose centre looks inside a cone around the optical axis.

use nalgebra::Vector3;

use super::{Lens, OpticsError};

/// Raw-pixel width of the LUCID PHX050S-P sensor.
pub const PHX050S_WIDTH_PX: u32 = 2448;

/// Raw-pixel height of the LUCID PHX050S-P sensor.
pub const PHX050S_HEIGHT_PX: u32 = 2048;

/// Largest sensor side (raw pixels) accepted by [`UnitTable::build`].
pub const MAX_SENSOR_SIDE_PX: u32 = 16_384;

/// One polarization unit and the ray it sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitRay {
    /// Unit row (raw rows 2·row and 2·row + 1).
    pub row: u32,
    /// Unit column (raw columns 2·col and 2·col + 1).
    pub col: u32,
    /// Raw-pixel column of the unit centre, 2·col + 0.5.
    pub u: f64,
    /// Raw-pixel row of the unit centre, 2·row + 0.5.
    pub v: f64,
    /// Unit view direction in camera frame C.
    pub dir: Vector3<f64>,
    /// atan2(v − cy, u − cx) in radians: azimuth of the unit in the image
    /// around the principal point.
    pub image_azimuth: f64,
}

/// All polarization units whose view direction lies within half of
/// `fov_full_deg` of +z, in row-major order (row, then column).
#[derive(Debug, Clone, PartialEq)]
pub struct UnitTable {
    /// Number of unit rows of the sensor (height_px / 2).
    pub unit_rows: u32,
    /// Number of unit columns of the sensor (width_px / 2).
    pub unit_cols: u32,
    /// Full field of view (cone apex angle) in degrees.
    pub fov_full_deg: f64,
    /// The selected units, row-major.
    pub rays: Vec<UnitRay>,
}

impl UnitTable {
    /// Builds the table for `lens` on a `width_px × height_px` raw sensor
    /// (both even, non-zero, at most [`MAX_SENSOR_SIDE_PX`]) keeping every unit
    /// with θ = atan2(hypot(dx, dy), dz) ≤ fov_full_deg / 2.
    ///
    /// Units whose centre cannot be unprojected (outside the lens model's
    /// domain) are left out. For equidistant and Kannala–Brandt lenses only the
    /// columns inside the image ellipse of the cone (plus a margin) are
    /// unprojected; pinholes are unprojected everywhere.
    ///
    /// Errors: odd or zero sizes, oversize sensor, FOV not a finite number in
    /// (0, 360), invalid lens, principal point off the sensor, or no unit
    /// inside the FOV.
    pub fn build(
        lens: &Lens,
        width_px: u32,
        height_px: u32,
        fov_full_deg: f64,
    ) -> Result<UnitTable, OpticsError> {
        if width_px == 0
            || height_px == 0
            || !width_px.is_multiple_of(2)
            || !height_px.is_multiple_of(2)
        {
            return Err(OpticsError::InvalidSensorSize {
                width_px,
                height_px,
            });
        }
        if width_px > MAX_SENSOR_SIDE_PX || height_px > MAX_SENSOR_SIDE_PX {
            return Err(OpticsError::SensorTooLarge {
                width_px,
                height_px,
                max_px: MAX_SENSOR_SIDE_PX,
            });
        }
        if !(fov_full_deg.is_finite() && fov_full_deg > 0.0 && fov_full_deg < 360.0) {
            return Err(OpticsError::InvalidFov { fov_full_deg });
        }
        let model = lens.prepare()?;
        let (cx, cy) = lens.principal_point();
        let on_sensor = (-0.5..=f64::from(width_px) - 0.5).contains(&cx)
            && (-0.5..=f64::from(height_px) - 0.5).contains(&cy);
        if !on_sensor {
            return Err(OpticsError::PrincipalPointOffSensor {
                cx,
                cy,
                width_px,
                height_px,
            });
        }

        let unit_rows = height_px / 2;
        let unit_cols = width_px / 2;
        let half = (fov_full_deg * 0.5).to_radians();
        let ellipse = model.cone_ellipse(half);
        let last_col = f64::from(unit_cols - 1);
        let mut rays = Vec::new();

        for row in 0..unit_rows {
            let v = 2.0 * f64::from(row) + 0.5;
            let (c_lo, c_hi) = match ellipse {
                Some((fx, fy, ecx, ecy, rho)) => {
                    // Slightly enlarged so rounding never drops a unit; the
                    // exact θ test below decides.
                    let rho = rho * (1.0 + 1e-9) + 1e-9;
                    let y = (v - ecy) / fy;
                    if y.abs() > rho {
                        continue;
                    }
                    let w = fx * (rho * rho - y * y).max(0.0).sqrt();
                    // Unit centre u = 2c + 0.5; one extra column each side.
                    let lo = ((ecx - w - 0.5) / 2.0).floor() - 1.0;
                    let hi = ((ecx + w - 0.5) / 2.0).ceil() + 1.0;
                    if hi < 0.0 || lo > last_col {
                        continue;
                    }
                    // Both clamped into [0, last_col], so the casts are exact.
                    (lo.max(0.0) as u32, hi.min(last_col) as u32)
                }
                None => (0, unit_cols - 1),
            };
            for col in c_lo..=c_hi {
                let u = 2.0 * f64::from(col) + 0.5;
                let Ok(dir) = model.unproject(u, v) else {
                    continue;
                };
                let theta = dir.x.hypot(dir.y).atan2(dir.z);
                if theta <= half {
                    rays.push(UnitRay {
                        row,
                        col,
                        u,
                        v,
                        dir,
                        image_azimuth: (v - cy).atan2(u - cx),
                    });
                }
            }
        }

        if rays.is_empty() {
            return Err(OpticsError::EmptyFov {
                fov_full_deg,
                width_px,
                height_px,
            });
        }
        Ok(UnitTable {
            unit_rows,
            unit_cols,
            fov_full_deg,
            rays,
        })
    }

    /// Half of the full field of view, in radians (the cone half-angle).
    pub fn fov_half_angle_rad(&self) -> f64 {
        (self.fov_full_deg * 0.5).to_radians()
    }

    /// Number of units in the table.
    pub fn len(&self) -> usize {
        self.rays.len()
    }

    /// True when the table holds no unit (never for a table from `build`).
    pub fn is_empty(&self) -> bool {
        self.rays.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;
    use std::f64::consts::PI;

    use super::*;

    const F: f64 = 1.8e-3 / 3.45e-6;

    fn theta_of(d: &Vector3<f64>) -> f64 {
        d.x.hypot(d.y).atan2(d.z)
    }

    fn default_table(fov: f64) -> UnitTable {
        UnitTable::build(
            &Lens::default_phx050s_fe185(),
            PHX050S_WIDTH_PX,
            PHX050S_HEIGHT_PX,
            fov,
        )
        .unwrap()
    }

    /// π (f·θ_half)² / 4: the number of 2×2 units in the cone's image disc.
    fn equidistant_expected(fov: f64) -> f64 {
        let r = F * (fov / 2.0_f64).to_radians();
        PI * r * r / 4.0
    }

    fn assert_count(table: &UnitTable, expected: f64, rel: f64) {
        let n = table.len() as f64;
        assert!(
            (n - expected).abs() <= rel * expected,
            "count {n}, expected {expected:.0} ± {:.1} %",
            rel * 100.0
        );
    }

    #[test]
    fn default_counts_match_disc_area() {
        let t88 = default_table(88.0);
        let e88 = equidistant_expected(88.0);
        assert!((e88 - 126_082.0).abs() < 10.0, "{e88}");
        assert_count(&t88, e88, 0.005);
        assert_count(&default_table(51.8), equidistant_expected(51.8), 0.005);
        assert_count(&default_table(69.1), equidistant_expected(69.1), 0.005);
        // Full 185° lens: the disc (r ≈ 842 px) fits on the sensor.
        assert_count(&default_table(185.0), equidistant_expected(185.0), 0.005);
        assert_eq!((t88.unit_rows, t88.unit_cols), (1024, 1224));
        assert!((t88.fov_half_angle_rad() - 44f64.to_radians()).abs() < 1e-15);
        assert!(!t88.is_empty());
    }

    #[test]
    fn rays_inside_neighbours_outside_row_major() {
        let lens = Lens::default_phx050s_fe185();
        let table = default_table(88.0);
        let half = table.fov_half_angle_rad();
        let set: HashSet<(u32, u32)> = table.rays.iter().map(|r| (r.row, r.col)).collect();
        assert_eq!(set.len(), table.len());
        let mut excluded_checked = 0;
        for (i, ray) in table.rays.iter().enumerate() {
            assert_eq!(ray.u, 2.0 * f64::from(ray.col) + 0.5);
            assert_eq!(ray.v, 2.0 * f64::from(ray.row) + 0.5);
            assert!(theta_of(&ray.dir) <= half);
            assert!((ray.dir.norm() - 1.0).abs() < 1e-14);
            let az = (ray.v - 1023.5).atan2(ray.u - 1223.5);
            assert_eq!(ray.image_azimuth, az);
            if i > 0 {
                let prev = &table.rays[i - 1];
                assert!((prev.row, prev.col) < (ray.row, ray.col));
            }
            let neighbours = [
                (ray.row.wrapping_sub(1), ray.col),
                (ray.row + 1, ray.col),
                (ray.row, ray.col.wrapping_sub(1)),
                (ray.row, ray.col + 1),
            ];
            for (r, c) in neighbours {
                if r >= table.unit_rows || c >= table.unit_cols || set.contains(&(r, c)) {
                    continue;
                }
                let d = lens
                    .unproject(2.0 * f64::from(c) + 0.5, 2.0 * f64::from(r) + 0.5)
                    .unwrap();
                assert!(theta_of(&d) > half);
                excluded_checked += 1;
            }
        }
        // The boundary ring has on the order of 2π·200 units.
        assert!(excluded_checked > 1000, "{excluded_checked}");
    }

    #[test]
    fn tiny_fov_around_principal_point() {
        // (1223.5, 1023.5) is the corner shared by four units whose centres
        // sit √2 raw px away, i.e. θ = √2 / f = 0.1553°.
        let lens = Lens::default_phx050s_fe185();
        let err = UnitTable::build(&lens, 2448, 2048, 0.3).unwrap_err();
        assert!(matches!(err, OpticsError::EmptyFov { .. }), "{err}");
        let table = UnitTable::build(&lens, 2448, 2048, 0.32).unwrap();
        let cells: Vec<(u32, u32)> = table.rays.iter().map(|r| (r.row, r.col)).collect();
        assert_eq!(cells, vec![(511, 611), (511, 612), (512, 611), (512, 612)]);
        let expected = 2f64.sqrt() / F;
        for ray in &table.rays {
            assert!((theta_of(&ray.dir) - expected).abs() < 1e-12);
        }
        let az: Vec<f64> = table
            .rays
            .iter()
            .map(|r| r.image_azimuth.to_degrees())
            .collect();
        for (a, e) in az.iter().zip([-135.0, -45.0, 135.0, 45.0]) {
            assert!((a - e).abs() < 1e-9, "{a}");
        }
    }

    #[test]
    fn asymmetric_fisheye_count_is_ellipse_area() {
        let (fx, fy) = (510.0, 540.0);
        let lens = Lens::Fisheye {
            fx,
            fy,
            cx: 1200.3,
            cy: 1010.8,
            k: [0.0; 4],
        };
        let table = UnitTable::build(&lens, 2448, 2048, 88.0).unwrap();
        let a = 44f64.to_radians();
        assert_count(&table, PI * fx * fy * a * a / 4.0, 0.005);
        let half = table.fov_half_angle_rad();
        assert!(table.rays.iter().all(|r| theta_of(&r.dir) <= half));
    }

    #[test]
    fn pinhole_full_scan_count() {
        // No distortion: θ ≤ 30° ⇔ r ≤ f·tan 30° = 173.2 px.
        let f = 300.0;
        let lens = Lens::Pinhole {
            fx: f,
            fy: f,
            cx: 319.5,
            cy: 239.5,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        let table = UnitTable::build(&lens, 640, 480, 60.0).unwrap();
        let r = f * 30f64.to_radians().tan();
        assert_count(&table, PI * r * r / 4.0, 0.01);
        // A FOV wider than the sensor keeps every unit.
        let all = UnitTable::build(&lens, 640, 480, 170.0).unwrap();
        assert_eq!(all.len(), 320 * 240);
    }

    #[test]
    fn small_sensor_layout() {
        let lens = Lens::Equidistant {
            f: 2.0,
            cx: 3.5,
            cy: 2.5,
        };
        let table = UnitTable::build(&lens, 8, 6, 359.0).unwrap();
        assert_eq!((table.unit_rows, table.unit_cols), (3, 4));
        assert_eq!(table.len(), 12);
        for (i, ray) in table.rays.iter().enumerate() {
            let i = u32::try_from(i).unwrap();
            assert_eq!((ray.row, ray.col), (i / 4, i % 4));
            assert_eq!(
                (ray.u, ray.v),
                (2.0 * f64::from(i % 4) + 0.5, 2.0 * f64::from(i / 4) + 0.5)
            );
        }
    }

    #[test]
    fn build_errors() {
        let lens = Lens::default_phx050s_fe185();
        assert!(matches!(
            UnitTable::build(&lens, 2447, 2048, 88.0),
            Err(OpticsError::InvalidSensorSize { .. })
        ));
        assert!(matches!(
            UnitTable::build(&lens, 2448, 0, 88.0),
            Err(OpticsError::InvalidSensorSize { .. })
        ));
        assert!(matches!(
            UnitTable::build(&lens, 1 << 18, 2048, 88.0),
            Err(OpticsError::SensorTooLarge { .. })
        ));
        for fov in [0.0, -5.0, 360.0, 400.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                UnitTable::build(&lens, 2448, 2048, fov),
                Err(OpticsError::InvalidFov { .. })
            ));
        }
        let off = lens.with_principal_offset(2000.0, 0.0);
        let err = UnitTable::build(&off, 2448, 2048, 88.0).unwrap_err();
        assert!(
            matches!(err, OpticsError::PrincipalPointOffSensor { .. }),
            "{err}"
        );
        let bad = Lens::Equidistant {
            f: f64::NAN,
            cx: 1223.5,
            cy: 1023.5,
        };
        assert!(matches!(
            UnitTable::build(&bad, 2448, 2048, 88.0),
            Err(OpticsError::InvalidLensParameter { name: "f", .. })
        ));
    }

    #[test]
    fn roi_table_matches_full_table() {
        // A 1024×1024 ROI at (712, 512) with the shifted lens selects the same
        // sky: same directions at unit centres shifted by (356, 256) units.
        let lens = Lens::default_phx050s_fe185();
        let full = default_table(88.0);
        let roi = UnitTable::build(&lens.for_roi(712.0, 512.0), 1024, 1024, 88.0).unwrap();
        assert_eq!(roi.len(), full.len());
        for (a, b) in full.rays.iter().zip(&roi.rays) {
            assert_eq!((a.row, a.col), (b.row + 256, b.col + 356));
            assert!((a.dir - b.dir).norm() < 1e-12);
        }
    }
}
