//! `sensor_msgs/msg/CameraInfo`: the lens of a recording's images, in ROS terms.
//!
//! [`CameraInfoMsg::from_lens`] maps the configured lens and a frame's readout onto the ROS
//! fields (see the [recording module](crate::formats::recording) for the table): the
//! equidistant fisheye r = f·θ and the OpenCV fisheye (Kannala–Brandt) are ROS's
//! `equidistant` model (the one of OpenCV's `cv::fisheye`, D = [k1, k2, k3, k4], all zero for
//! the ideal lens), the OpenCV pinhole with radial-tangential distortion is `plumb_bob`
//! (D = [k1, k2, p1, p2, k3]).

use super::{CdrError, Decoder, Encoder, Header};
use crate::measure::Readout;
use crate::optics::Lens;

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RegionOfInterest {
    /// Leftmost column, full-resolution pixels.
    pub x_offset: u32,
    /// Topmost row.
    pub y_offset: u32,
    /// Rows; 0 with everything else 0 means the full resolution.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether a rectified ROI should be computed from this raw one.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`. Matrices are row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInfoMsg {
    /// Stamp (the first frame it applies to) and the camera's frame.
    pub header: Header,
    /// Rows of the calibrated image (the full sensor).
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// `equidistant` or `plumb_bob`.
    pub distortion_model: String,
    /// Distortion coefficients of the model.
    pub d: Vec<f64>,
    /// Intrinsic matrix K (3×3).
    pub k: [f64; 9],
    /// Rectification matrix R (3×3): the identity for a monocular camera.
    pub r: [f64; 9],
    /// Projection matrix P (3×4): K with a zero fourth column.
    pub p: [f64; 12],
    /// Horizontal binning; 0 is none.
    pub binning_x: u32,
    /// Vertical binning; 0 is none.
    pub binning_y: u32,
    /// The delivered region of the full sensor.
    pub roi: RegionOfInterest,
}

impl CameraInfoMsg {
    /// The camera information of frames of `width`×`height` raw pixels read out as
    /// `readout` (None: the full, unmirrored sensor of the frame's size) through `lens`, whose
    /// intrinsics refer to the full, unmirrored sensor.
    ///
    /// K, D and P describe the full sensor image as the camera reads it out: where the
    /// readout mirrors, the principal point is mirrored (cx' = W − 1 − cx, cy' = H − 1 − cy,
    /// pixel centres at integer coordinates as in OpenCV) and so is the sign of the
    /// tangential coefficient that changes with it (p2 with ReverseX, p1 with ReverseY). A
    /// region of interest is `roi`, in those coordinates; a full frame has `roi` all zero.
    pub fn from_lens(
        header: Header,
        lens: &Lens,
        readout: Option<Readout>,
        width: u32,
        height: u32,
    ) -> Self {
        let ro = readout.unwrap_or_else(|| Readout::full(width, height));
        let (sw, sh) = (f64::from(ro.sensor_width), f64::from(ro.sensor_height));
        let mirror = |c: f64, flip: bool, size: f64| if flip { size - 1.0 - c } else { c };
        let (model, fx, fy, cx, cy, d) = match *lens {
            Lens::Equidistant { f, cx, cy } => ("equidistant", f, f, cx, cy, vec![0.0; 4]),
            Lens::Fisheye { fx, fy, cx, cy, k } => ("equidistant", fx, fy, cx, cy, k.to_vec()),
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
                let p1 = if ro.reverse_y { -p1 } else { p1 };
                let p2 = if ro.reverse_x { -p2 } else { p2 };
                ("plumb_bob", fx, fy, cx, cy, vec![k1, k2, p1, p2, k3])
            }
        };
        let (cx, cy) = (mirror(cx, ro.reverse_x, sw), mirror(cy, ro.reverse_y, sh));
        let full = ro.offset_x == 0
            && ro.offset_y == 0
            && ro.sensor_width == width
            && ro.sensor_height == height;
        CameraInfoMsg {
            header,
            height: ro.sensor_height,
            width: ro.sensor_width,
            distortion_model: model.into(),
            d,
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: if full {
                RegionOfInterest::default()
            } else {
                RegionOfInterest {
                    x_offset: ro.offset_x,
                    y_offset: ro.offset_y,
                    height,
                    width,
                    do_rectify: false,
                }
            },
        }
    }

    /// Whether `other` describes the same camera (everything but the header).
    pub fn same_camera(&self, other: &CameraInfoMsg) -> bool {
        let bits = |m: &CameraInfoMsg| -> Vec<u64> {
            m.d.iter()
                .chain(&m.k)
                .chain(&m.r)
                .chain(&m.p)
                .map(|v| v.to_bits())
                .collect()
        };
        (
            self.height,
            self.width,
            &self.distortion_model,
            self.binning_x,
            self.binning_y,
            self.roi,
        ) == (
            other.height,
            other.width,
            &other.distortion_model,
            other.binning_x,
            other.binning_y,
            other.roi,
        ) && bits(self) == bits(other)
    }
}

/// Encodes camera information as little-endian CDR with its encapsulation header.
pub fn encode_camera_info(m: &CameraInfoMsg) -> Vec<u8> {
    let mut e = Encoder::with_capacity(
        m.header.frame_id.len() + m.distortion_model.len() + 8 * m.d.len() + 320,
    );
    e.header(&m.header);
    e.u32(m.height);
    e.u32(m.width);
    e.string(&m.distortion_model);
    e.f64_seq(&m.d);
    e.f64_array(&m.k);
    e.f64_array(&m.r);
    e.f64_array(&m.p);
    e.u32(m.binning_x);
    e.u32(m.binning_y);
    e.u32(m.roi.x_offset);
    e.u32(m.roi.y_offset);
    e.u32(m.roi.height);
    e.u32(m.roi.width);
    e.bool(m.roi.do_rectify);
    e.buf
}

/// Decodes a CDR `sensor_msgs/msg/CameraInfo`, checking every length.
pub fn decode_camera_info(data: &[u8]) -> Result<CameraInfoMsg, CdrError> {
    let mut d = Decoder::new(data)?;
    Ok(CameraInfoMsg {
        header: d.header()?,
        height: d.u32("height")?,
        width: d.u32("width")?,
        distortion_model: d.string("distortion_model")?,
        d: d.f64_seq("d")?,
        k: d.f64s("k")?,
        r: d.f64s("r")?,
        p: d.f64s("p")?,
        binning_x: d.u32("binning_x")?,
        binning_y: d.u32("binning_y")?,
        roi: RegionOfInterest {
            x_offset: d.u32("roi.x_offset")?,
            y_offset: d.u32("roi.y_offset")?,
            height: d.u32("roi.height")?,
            width: d.u32("roi.width")?,
            do_rectify: d.bool("roi.do_rectify")?,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            stamp: super::super::Time { sec: 7, nanosec: 9 },
            frame_id: "camera".into(),
        }
    }

    #[test]
    fn the_default_lens_is_an_ideal_equidistant_fisheye() {
        let lens = Lens::default_phx050s_fe185();
        let m = CameraInfoMsg::from_lens(header(), &lens, None, 2448, 2048);
        let f = 1.8e-3 / 3.45e-6;
        assert_eq!(m.distortion_model, "equidistant");
        assert_eq!(m.d, vec![0.0; 4]);
        assert_eq!((m.width, m.height), (2448, 2048));
        assert!((m.k[0] - f).abs() < 1e-9 && (m.k[4] - f).abs() < 1e-9);
        assert_eq!((m.k[2], m.k[5], m.k[8]), (1223.5, 1023.5, 1.0));
        assert_eq!(m.p[..3], m.k[..3]);
        assert_eq!(m.roi, RegionOfInterest::default());
        let b = encode_camera_info(&m);
        let back = decode_camera_info(&b).unwrap();
        assert_eq!(back, m);
        for cut in 0..b.len() {
            assert!(decode_camera_info(&b[..cut]).is_err(), "{cut}");
        }
    }

    #[test]
    fn mirrored_readouts_and_rois_move_the_principal_point() {
        let lens = Lens::Pinhole {
            fx: 1000.0,
            fy: 1001.0,
            cx: 1200.25,
            cy: 1000.75,
            k1: -0.1,
            k2: 0.01,
            p1: 0.001,
            p2: -0.002,
            k3: 0.0,
        };
        let ro = Readout {
            sensor_width: 2448,
            sensor_height: 2048,
            offset_x: 424,
            offset_y: 224,
            reverse_x: true,
            reverse_y: false,
        };
        let m = CameraInfoMsg::from_lens(header(), &lens, Some(ro), 1600, 1600);
        assert_eq!(m.distortion_model, "plumb_bob");
        assert_eq!(m.d, vec![-0.1, 0.01, 0.001, 0.002, 0.0]);
        assert_eq!((m.k[2], m.k[5]), (2447.0 - 1200.25, 1000.75));
        assert_eq!(
            m.roi,
            RegionOfInterest {
                x_offset: 424,
                y_offset: 224,
                height: 1600,
                width: 1600,
                do_rectify: false
            }
        );
        assert!(!m.same_camera(&CameraInfoMsg::from_lens(header(), &lens, None, 2448, 2048)));
        let mut later = m.clone();
        later.header.stamp.sec += 1;
        assert!(m.same_camera(&later));
        let fisheye = Lens::Fisheye {
            fx: 520.0,
            fy: 521.0,
            cx: 1223.5,
            cy: 1023.5,
            k: [0.01, -0.002, 0.0003, -0.00004],
        };
        let m = CameraInfoMsg::from_lens(header(), &fisheye, None, 2448, 2048);
        assert_eq!(m.distortion_model, "equidistant");
        assert_eq!(m.d, vec![0.01, -0.002, 0.0003, -0.00004]);
    }

    #[test]
    fn a_distortion_count_beyond_the_message_is_refused_before_allocating() {
        let m =
            CameraInfoMsg::from_lens(header(), &Lens::default_phx050s_fe185(), None, 2448, 2048);
        let mut b = encode_camera_info(&m);
        // stamp @0..8, frame_id "camera" @8..19, pad, height @20, width @24,
        // distortion_model "equidistant" (12) @28..44, d count @44.
        assert_eq!(&b[4 + 44..4 + 48], &4u32.to_le_bytes());
        b[4 + 44..4 + 48].copy_from_slice(&0x4000_0000u32.to_le_bytes());
        let err = decode_camera_info(&b).unwrap_err();
        assert!(
            matches!(err, CdrError::UnexpectedEnd { field: "d", .. }),
            "{err}"
        );
    }
}
