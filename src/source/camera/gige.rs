//! The camera source proper: a GigE Vision camera through aravis.
//!
//! The acquisition thread owns the `Camera` and its `Stream`. A complete buffer popped from
//! the stream is lent to the frame that carries it through the pipeline, without copying its
//! pixels; releasing the frame sends the buffer back over a channel, and the acquisition
//! thread pushes it onto the stream again. Frames with missing packets are counted and given
//! straight back. The camera counts as lost on aravis's control-lost signal or when no
//! complete frame arrives for `frame_timeout_s`; it is then reopened with exponential
//! backoff, and acquisition resumes without restarting the daemon.

use super::{
    bright_level, bright_level_of, describe_found, link, pixel_format_name, region, select_device,
    AutoExposure, Backoff, DeviceEntry,
};
use crate::daemon_config::{CameraSection, ExposureMode};
use crate::measure::Readout;
use crate::pixel::PixelFormat;
use crate::service::metrics::{Metrics, SourceState};
use crate::source::{Frame, FrameSource, LentBytes, Next, SourceError, SourceGeometry};
use aravis::glib::prelude::Cast;
use aravis::prelude::*;
use aravis::{Buffer, BufferStatus, Camera, GvStream, GvStreamPacketResend, GvStreamSocketBuffer};
use crossbeam_channel::{unbounded, Receiver, Sender};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How often the camera's `DeviceTemperature` is read while streaming.
const TEMPERATURE_PERIOD: Duration = Duration::from_secs(2);

/// aravis keeps one global device list; discovery and opening go through this lock.
static DISCOVERY: Mutex<()> = Mutex::new(());

/// Runs GigE Vision discovery and lists what answered.
pub fn discover() -> Vec<DeviceEntry> {
    let _guard = DISCOVERY.lock().unwrap_or_else(|p| p.into_inner());
    // SAFETY: aravis's global device list is only touched while DISCOVERY is held, and the
    // strings it returns are copied before the lock is released.
    unsafe {
        aravis_sys::arv_update_device_list();
        let n = aravis_sys::arv_get_n_devices();
        let s = |p: *const std::os::raw::c_char| {
            if p.is_null() {
                String::new()
            } else {
                std::ffi::CStr::from_ptr(p).to_string_lossy().into_owned()
            }
        };
        (0..n)
            .filter(|&i| s(aravis_sys::arv_get_device_protocol(i)) == "GigEVision")
            .map(|i| DeviceEntry {
                id: s(aravis_sys::arv_get_device_id(i)),
                vendor: s(aravis_sys::arv_get_device_vendor(i)),
                model: s(aravis_sys::arv_get_device_model(i)),
                serial: s(aravis_sys::arv_get_device_serial_nbr(i)),
                address: s(aravis_sys::arv_get_device_address(i)),
                mac: s(aravis_sys::arv_get_device_physical_id(i)),
            })
            .collect()
    }
}

/// A stream buffer lent to a frame; dropping it sends it home to be pushed again.
struct LentBuffer {
    buffer: Option<Buffer>,
    ptr: *const u8,
    len: usize,
    generation: u64,
    home: Sender<(u64, Buffer)>,
}

// SAFETY: `ptr` points into the memory `buffer` owns, which aravis does not touch while the
// buffer is out of the stream; `Buffer` itself is Send.
unsafe impl Send for LentBuffer {}

impl LentBytes for LentBuffer {
    fn bytes(&self) -> &[u8] {
        // SAFETY: see the Send impl; the buffer outlives the borrow of `self`.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
}

impl Drop for LentBuffer {
    fn drop(&mut self) {
        if let Some(b) = self.buffer.take() {
            // A closed channel means the source is gone; the buffer is then freed.
            let _ = self.home.send((self.generation, b));
        }
    }
}

/// What was applied on connect.
#[derive(Debug, Clone, PartialEq)]
struct Applied {
    format: PixelFormat,
    roi: (u32, u32, u32, u32),
    reverse: (bool, bool),
    exposure_us: Option<f64>,
    gain_db: Option<f64>,
    frame_rate_hz: Option<f64>,
    packet_size: Option<u32>,
    /// The camera's own auto-exposure or auto-gain stayed on.
    camera_auto_conflict: bool,
}

struct Connection {
    camera: Camera,
    stream: aravis::Stream,
    payload: usize,
    applied: Applied,
    lost: Arc<AtomicBool>,
    generation: u64,
    last_frame: Instant,
    frames: u64,
    /// The last `DeviceTemperature` read, °C, and when it is next read (`None`: not offered).
    temperature: Option<(f64, Instant)>,
}

impl Drop for Connection {
    fn drop(&mut self) {
        // A lost camera does not answer: stopping it would wait out every GVCP retry.
        if !self.lost.load(Ordering::SeqCst) {
            let _ = self.camera.stop_acquisition();
        }
    }
}

/// Why connecting failed.
#[derive(Debug)]
enum ConnectError {
    /// The camera is not there or does not answer (yet): retried.
    Unreachable(String),
    /// The camera answered but cannot be configured as asked: a configuration error.
    Refused(String),
}

impl std::fmt::Display for ConnectError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConnectError::Unreachable(m) | ConnectError::Refused(m) => f.write_str(m),
        }
    }
}

/// The GigE Vision camera source.
pub struct CameraSource {
    cfg: CameraSection,
    metrics: Option<Arc<Metrics>>,
    conn: Option<Connection>,
    generation: u64,
    home_tx: Sender<(u64, Buffer)>,
    home_rx: Receiver<(u64, Buffer)>,
    backoff: Backoff,
    next_attempt: Instant,
    ever_connected: bool,
    auto_exposure: Option<AutoExposure>,
    exposure_us: Option<f64>,
    metadata: Vec<(String, String)>,
    geometry: Option<SourceGeometry>,
    incomplete: u64,
}

impl CameraSource {
    /// A source for the `[source.camera]` settings; the camera is opened in `start`.
    pub fn new(cfg: CameraSection) -> Self {
        let (home_tx, home_rx) = unbounded();
        let [b0, b1] = cfg.reconnect_backoff_s;
        let auto_exposure = (cfg.exposure_mode == ExposureMode::Auto).then(|| {
            AutoExposure::new(
                cfg.auto_exposure_target,
                (cfg.exposure_range_us[0], cfg.exposure_range_us[1]),
                3,
            )
        });
        Self {
            backoff: Backoff::new(
                Duration::from_secs_f64(b0.max(0.01)),
                Duration::from_secs_f64(b1.max(0.01)),
            ),
            cfg,
            metrics: None,
            conn: None,
            generation: 0,
            home_tx,
            home_rx,
            next_attempt: Instant::now(),
            ever_connected: false,
            auto_exposure,
            exposure_us: None,
            metadata: Vec::new(),
            geometry: None,
            incomplete: 0,
        }
    }

    fn set_state(&self, s: SourceState) {
        if let Some(m) = &self.metrics {
            m.set_source_state(s);
        }
    }

    /// Opens the configured camera: the named one, or the first PHX050S-P.
    fn open_camera(&self) -> Result<(Camera, DeviceEntry), String> {
        let found = discover();
        let chosen = select_device(&self.cfg.device, &found).cloned();
        let name = match (&chosen, self.cfg.device.trim()) {
            (Some(d), _) => d.id.clone(),
            (None, "") => {
                return Err(format!(
                    "no PHX050S-P camera found ({}); name one with source.camera.device",
                    describe_found(&found)
                ))
            }
            // Perhaps a user-defined name, which discovery does not list: aravis matches it.
            (None, other) => other.to_string(),
        };
        let _guard = DISCOVERY.lock().unwrap_or_else(|p| p.into_inner());
        let camera = Camera::new(Some(&name)).map_err(|e| {
            format!(
                "cannot open camera {:?}: {} ({})",
                self.cfg.device,
                e.message(),
                describe_found(&found)
            )
        })?;
        Ok((camera, chosen.unwrap_or_default()))
    }

    /// Opens and configures the camera and starts streaming.
    fn connect(&mut self) -> Result<(), ConnectError> {
        let (camera, entry) = self.open_camera().map_err(ConnectError::Unreachable)?;
        self.configure(camera, entry).map_err(ConnectError::Refused)
    }

    /// Applies the settings to an opened camera and starts streaming.
    fn configure(&mut self, camera: Camera, entry: DeviceEntry) -> Result<(), String> {
        let text = |r: Result<aravis::glib::GString, aravis::glib::Error>| {
            r.map(|s| s.to_string()).unwrap_or_default()
        };
        let model = text(camera.model_name());
        let vendor = text(camera.vendor_name());
        let serial = text(camera.device_serial_number());
        let firmware = camera
            .string("DeviceFirmwareVersion")
            .or_else(|_| camera.string("DeviceVersion"))
            .map(|s| s.to_string())
            .unwrap_or_default();
        let user_id = camera
            .string("DeviceUserID")
            .map(|s| s.to_string())
            .unwrap_or_default();
        let _ = camera.stop_acquisition();
        let mut unsupported: Vec<String> = Vec::new();

        // Pixel format, by whichever name the camera gives the raw mosaic (LUCID's
        // polarization models: PolarizeMono8, …).
        let format = self.cfg.pixel_format.format;
        let available: Vec<String> = camera
            .dup_available_pixel_formats_as_strings()
            .map(|v| v.iter().map(|s| s.to_string()).collect())
            .unwrap_or_default();
        let format_name = pixel_format_name(self.cfg.pixel_format.name(), format, &available)
            .map_err(|e| format!("camera {model} {serial} {e}"))?
            .to_string();
        camera
            .set_pixel_format_from_string(&format_name)
            .map_err(|e| format!("setting PixelFormat {format_name}: {}", e.message()))?;

        // Region of interest.
        let (sw, sh) = camera
            .sensor_size()
            .map_err(|e| format!("reading the sensor size: {}", e.message()))?;
        let (ox, oy, w, h) = region(&self.cfg, (sw.max(0) as u32, sh.max(0) as u32))?;
        let _ = camera.set_binning(1, 1);
        camera
            .set_region(ox as i32, oy as i32, w as i32, h as i32)
            .map_err(|e| format!("setting the region {w}×{h}+{ox}+{oy}: {}", e.message()))?;
        let (rx, ry, rw, rh) = camera
            .region()
            .map_err(|e| format!("reading the region back: {}", e.message()))?;
        if (rx, ry, rw, rh) != (ox as i32, oy as i32, w as i32, h as i32) {
            return Err(format!(
                "the camera set the region {rw}×{rh}+{rx}+{ry} instead of {w}×{h}+{ox}+{oy}: use offsets and sizes it accepts (source.camera.roi)"
            ));
        }

        // Mirroring: read, not set; the engine's mosaic layout follows it.
        let mut reverse = [false, false];
        for (i, feature) in ["ReverseX", "ReverseY"].into_iter().enumerate() {
            match camera.boolean(feature) {
                Ok(v) => reverse[i] = v,
                Err(_) => unsupported.push(format!("{feature} (taken as off)")),
            }
        }

        // Exposure and gain: the daemon runs its own auto-exposure, so the camera's own
        // auto-exposure and auto-gain are off, as read back.
        let _ = camera.set_exposure_time_auto(aravis::Auto::Off);
        let _ = camera.set_gain_auto(aravis::Auto::Off);
        let mut auto_conflict: Vec<String> = Vec::new();
        for (feature, mode) in [
            ("ExposureAuto", camera.exposure_time_auto()),
            ("GainAuto", camera.gain_auto()),
        ] {
            // A camera without the feature has nothing of its own running.
            if let Ok(mode) = mode {
                if mode != aravis::Auto::Off {
                    auto_conflict.push(format!("{feature} = {mode:?}"));
                }
            }
        }
        let start_us = self.exposure_us.unwrap_or(self.cfg.exposure_us);
        let exposure_us = match camera.set_exposure_time(start_us) {
            Ok(()) => camera.exposure_time().ok(),
            Err(e) => {
                unsupported.push(format!("exposure time ({})", e.message()));
                None
            }
        };
        let gain_db = match camera.set_gain(self.cfg.gain_db) {
            Ok(()) => camera.gain().ok(),
            Err(e) => {
                unsupported.push(format!("gain ({})", e.message()));
                None
            }
        };
        // LUCID and most GenICam cameras ignore AcquisitionFrameRate unless
        // AcquisitionFrameRateEnable is set first (they run free-running without it).
        let _ = camera.set_boolean("AcquisitionFrameRateEnable", true);
        let frame_rate_hz = match camera.set_frame_rate(self.cfg.frame_rate_hz) {
            Ok(()) => camera.frame_rate().ok(),
            Err(e) => {
                unsupported.push(format!("frame rate ({})", e.message()));
                None
            }
        };

        // Packet size: negotiated and clamped to the path MTU, or as configured; then the
        // inter-packet delay.
        let gv_device = camera
            .device()
            .and_then(|d| d.downcast::<aravis::GvDevice>().ok());
        // The camera's address from discovery (opened by a user-defined name, it was not
        // matched before opening: by its serial number now).
        let address: Option<std::net::Ipv4Addr> = entry.address.parse().ok().or_else(|| {
            discover()
                .into_iter()
                .find(|d| d.serial == serial)
                .and_then(|d| d.address.parse().ok())
        });
        let path = address.map(link::path_to).unwrap_or_default();
        let packet_size = self.packet_size(&camera, &path, &mut unsupported);
        if let Some(gv) = &gv_device {
            // Keep the chosen size: no renegotiation when the stream is created.
            gv.set_packet_size_adjustment(aravis::GvPacketSizeAdjustment::Never);
        }
        let packet_delay_ns = if self.cfg.packet_delay_ns > 0 {
            match camera.gv_set_packet_delay(i64::from(self.cfg.packet_delay_ns)) {
                Ok(()) => camera.gv_get_packet_delay().ok(),
                Err(e) => {
                    unsupported.push(format!("inter-packet delay GevSCPD ({})", e.message()));
                    None
                }
            }
        } else {
            camera.gv_get_packet_delay().ok()
        };
        let temperature_c = camera.float("DeviceTemperature").ok();

        let stream = camera
            .create_stream()
            .map_err(|e| format!("creating the stream: {}", e.message()))?;
        if let Some(gv) = stream.downcast_ref::<GvStream>() {
            gv.set_packet_resend(if self.cfg.packet_resend {
                GvStreamPacketResend::Always
            } else {
                GvStreamPacketResend::Never
            });
            if self.cfg.socket_buffer_bytes == 0 {
                gv.set_socket_buffer(GvStreamSocketBuffer::Auto);
            } else {
                gv.set_socket_buffer(GvStreamSocketBuffer::Fixed);
                gv.set_socket_buffer_size(self.cfg.socket_buffer_bytes as i32);
            }
        }
        let payload = camera
            .payload()
            .map_err(|e| format!("reading the payload size: {}", e.message()))?
            as usize;
        let final_packet = camera.gv_get_packet_size().ok().or(packet_size);
        let link_warning = match (final_packet, path.speed_mbps) {
            (Some(size), Some(speed)) => link::link_warning(
                &path,
                link::StreamLoad {
                    payload_bytes: payload as u64,
                    packet_size: size,
                    packet_delay_ns: packet_delay_ns
                        .and_then(|d| u32::try_from(d).ok())
                        .unwrap_or(0),
                    link_mbps: speed,
                },
                frame_rate_hz.unwrap_or(self.cfg.frame_rate_hz),
            ),
            _ => None,
        };
        self.generation += 1;
        for _ in 0..self.cfg.stream_buffers {
            stream.push_buffer(Buffer::new_allocate(payload));
        }
        let lost = Arc::new(AtomicBool::new(false));
        if let Some(dev) = camera.device() {
            let flag = lost.clone();
            dev.connect_control_lost(move |_| flag.store(true, Ordering::SeqCst));
        }
        camera
            .start_acquisition()
            .map_err(|e| format!("starting acquisition: {}", e.message()))?;

        let applied = Applied {
            format,
            roi: (ox, oy, w, h),
            reverse: (reverse[0], reverse[1]),
            exposure_us,
            gain_db,
            frame_rate_hz,
            packet_size: final_packet,
            camera_auto_conflict: !auto_conflict.is_empty(),
        };
        let opt = |v: Option<f64>| v.map(|v| format!("{v}")).unwrap_or_else(|| "n/a".into());
        self.metadata = vec![
            ("vendor".into(), vendor.clone()),
            ("model".into(), model.clone()),
            ("serial".into(), serial.clone()),
            ("firmware".into(), firmware.clone()),
            ("user_id".into(), user_id),
            ("address".into(), entry.address.clone()),
            ("mac".into(), entry.mac.clone()),
            ("pixel_format".into(), format.name().into()),
            ("camera_pixel_format".into(), format_name.clone()),
            ("roi".into(), format!("{w}x{h}+{ox}+{oy}")),
            ("sensor".into(), format!("{sw}x{sh}")),
            ("reverse_x".into(), reverse[0].to_string()),
            ("reverse_y".into(), reverse[1].to_string()),
            ("exposure_us".into(), opt(exposure_us)),
            (
                "exposure_mode".into(),
                format!("{:?}", self.cfg.exposure_mode).to_lowercase(),
            ),
            ("gain_db".into(), opt(gain_db)),
            ("frame_rate_hz".into(), opt(frame_rate_hz)),
            (
                "packet_size".into(),
                final_packet.map(|p| p.to_string()).unwrap_or_default(),
            ),
            (
                "packet_delay_ns".into(),
                packet_delay_ns.map(|p| p.to_string()).unwrap_or_default(),
            ),
            ("packet_resend".into(), self.cfg.packet_resend.to_string()),
            (
                "interface".into(),
                path.interface.clone().unwrap_or_default(),
            ),
            (
                "path_mtu".into(),
                path.mtu.map(|m| m.to_string()).unwrap_or_default(),
            ),
            (
                "link_speed_mbps".into(),
                path.speed_mbps.map(|m| m.to_string()).unwrap_or_default(),
            ),
            ("device_temperature_c".into(), opt(temperature_c)),
        ];
        tracing::info!(
            %vendor, %model, %serial, %firmware, address = %entry.address,
            pixel_format = format.name(), camera_pixel_format = %format_name,
            roi = %format!("{w}x{h}+{ox}+{oy}"),
            reverse_x = reverse[0], reverse_y = reverse[1],
            exposure_us = %shown(exposure_us), gain_db = %shown(gain_db),
            frame_rate_hz = %shown(frame_rate_hz), packet_size = %shown(final_packet),
            packet_delay_ns = %shown(packet_delay_ns),
            interface = %shown(path.interface.as_deref()), path_mtu = %shown(path.mtu),
            link_speed_mbps = %shown(path.speed_mbps),
            device_temperature_c = %shown(temperature_c), payload,
            "camera connected"
        );
        if let Some(warning) = &link_warning {
            tracing::warn!(%model, %serial, "{warning}");
            self.metadata.push(("link_warning".into(), warning.clone()));
        }
        if !auto_conflict.is_empty() {
            let conflict = auto_conflict.join(", ");
            let consequence = if self.auto_exposure.is_some() {
                "the daemon's auto-exposure is suspended so that the two do not fight"
            } else {
                "the fixed exposure_us and gain_db are not what the camera uses"
            };
            tracing::warn!(
                %model, %serial,
                "the camera's own automatic control stays on ({conflict}) although it was switched off: {consequence}; turn it off on the camera"
            );
            self.metadata
                .push(("camera_auto_conflict".into(), conflict));
        }
        if let Some(m) = &self.metrics {
            m.set_camera_temperature_c(temperature_c.unwrap_or(f64::NAN));
        }
        if !unsupported.is_empty() {
            tracing::warn!(
                %model, %serial,
                "the camera does not support: {}",
                unsupported.join("; ")
            );
            self.metadata
                .push(("unsupported".into(), unsupported.join("; ")));
        }
        self.geometry = Some(SourceGeometry {
            width: w,
            height: h,
            readout: Readout {
                sensor_width: sw.max(0) as u32,
                sensor_height: sh.max(0) as u32,
                offset_x: ox,
                offset_y: oy,
                reverse_x: reverse[0],
                reverse_y: reverse[1],
            },
        });
        self.exposure_us = exposure_us;
        self.conn = Some(Connection {
            camera,
            stream,
            payload,
            applied,
            lost,
            generation: self.generation,
            last_frame: Instant::now(),
            frames: 0,
            temperature: temperature_c.map(|t| (t, Instant::now() + TEMPERATURE_PERIOD)),
        });
        Ok(())
    }

    /// Sets the stream packet size: the configured one, or aravis's negotiated one clamped
    /// to the path MTU (aravis can negotiate past it, and a fragmented stream is several
    /// times slower). Returns the size set.
    fn packet_size(
        &self,
        camera: &Camera,
        path: &link::Path,
        unsupported: &mut Vec<String>,
    ) -> Option<u32> {
        let configured = self.cfg.packet_size;
        let set = if configured == 0 {
            camera.gv_auto_packet_size()
        } else {
            camera.gv_set_packet_size(configured as i32)
        };
        if let Err(e) = set {
            unsupported.push(format!("packet size ({})", e.message()));
        }
        let current = camera.gv_get_packet_size().ok()?;
        let Some(mtu) = path.mtu else {
            tracing::warn!(
                packet_size = current,
                "the MTU of the path to the camera is not known: the packet size is not checked against it"
            );
            return Some(current);
        };
        if current <= mtu {
            return Some(current);
        }
        let interface = path.interface.as_deref().unwrap_or("?");
        if configured != 0 {
            tracing::warn!(
                packet_size = current, path_mtu = mtu, %interface,
                "source.camera.packet_size is larger than the path MTU: every packet is fragmented, which slows the stream several times"
            );
            return Some(current);
        }
        let range = link::PacketRange::from_feature(
            camera.integer_bounds("GevSCPSPacketSize").ok(),
            camera.integer_increment("GevSCPSPacketSize").ok(),
        );
        let Some(fit) = link::fitting_packet_size(current, mtu, range) else {
            tracing::warn!(
                packet_size = current, path_mtu = mtu, %interface,
                "no packet size the camera accepts fits the path MTU"
            );
            return Some(current);
        };
        match camera.gv_set_packet_size(fit as i32) {
            Ok(()) => {
                let now = camera.gv_get_packet_size().unwrap_or(fit);
                tracing::info!(
                    negotiated = current, packet_size = now, path_mtu = mtu, %interface,
                    "the negotiated packet size exceeded the path MTU: clamped"
                );
                Some(now)
            }
            Err(e) => {
                unsupported.push(format!("packet size {fit} ({})", e.message()));
                Some(current)
            }
        }
    }

    /// Drops the connection after a loss, counting it.
    fn lose(&mut self, why: &str) {
        if let Some(conn) = self.conn.take() {
            if let Some(m) = &self.metrics {
                m.inc_source_restarts();
            }
            tracing::warn!(reason = why, "camera lost; reconnecting");
            conn.lost.store(true, Ordering::SeqCst);
            // Releasing the device talks to it (and waits out its timeouts when it is gone):
            // not on the acquisition thread.
            let _ = std::thread::Builder::new()
                .name("camera-release".into())
                .spawn(move || drop(conn));
        }
        self.set_state(SourceState::Lost);
        self.next_attempt = Instant::now() + self.backoff.next_wait();
    }

    /// Pushes buffers released by the pipeline back onto the stream.
    fn take_buffers_home(&mut self) {
        while let Ok((generation, buffer)) = self.home_rx.try_recv() {
            match &self.conn {
                Some(c) if c.generation == generation => c.stream.push_buffer(buffer),
                // From an earlier connection: freed (the new stream has its own).
                _ => drop(buffer),
            }
        }
    }

    fn auto_expose(&mut self, frame: &Frame) {
        let (Some(ae), Some(conn)) = (self.auto_exposure.as_mut(), self.conn.as_ref()) else {
            return;
        };
        if conn.applied.camera_auto_conflict {
            return;
        }
        let Some(current) = self.exposure_us else {
            return;
        };
        let (bpp, bits) = match frame.format {
            PixelFormat::Mono8 => (1, 8),
            PixelFormat::Mono16 => (2, 16),
            PixelFormat::Mono12 => (2, 12),
            // Packed 12-bit: the high byte of every pixel pair's first pixel is byte 0.
            PixelFormat::Mono12p | PixelFormat::Mono12Packed => (0, 12),
        };
        let level = if bpp == 0 {
            packed_bright_level(
                frame.bytes(),
                frame.width as usize,
                frame.height as usize,
                frame.format,
            )
        } else {
            bright_level(
                frame.bytes(),
                frame.width as usize,
                frame.height as usize,
                bpp,
                bits,
                8,
            )
        };
        if let Some(next) = ae.update(level, current) {
            match conn.camera.set_exposure_time(next) {
                Ok(()) => {
                    let applied = conn.camera.exposure_time().unwrap_or(next);
                    tracing::debug!(level, from_us = current, to_us = applied, "auto-exposure");
                    self.exposure_us = Some(applied);
                }
                Err(e) => {
                    tracing::warn!(error = %e.message(), "auto-exposure: setting the exposure failed")
                }
            }
        }
    }
}

/// The bright level of a packed 12-bit mosaic, from the first pixel of every 8th pixel pair
/// on every 8th row: GigE Vision Mono12Packed keeps its bits 11..4 in the pair's first byte;
/// PFNC Mono12p keeps bits 7..0 there and bits 11..8 in the low nibble of the second.
fn packed_bright_level(data: &[u8], width: usize, height: usize, format: PixelFormat) -> f64 {
    let row = width / 2 * 3;
    let samples = (0..height).step_by(8).flat_map(move |y| {
        (0..width / 2).step_by(8).filter_map(move |p| {
            let i = y * row + p * 3;
            data.get(i..i + 2).map(|b| match format {
                PixelFormat::Mono12Packed => b[0],
                _ => ((u16::from(b[1] & 0x0f) << 8 | u16::from(b[0])) >> 4) as u8,
            })
        })
    });
    bright_level_of(samples)
}

impl FrameSource for CameraSource {
    fn describe(&self) -> String {
        let who = if self.cfg.device.trim().is_empty() {
            "first PHX050S-P".to_string()
        } else {
            self.cfg.device.clone()
        };
        format!("GigE Vision camera {who} ({})", self.cfg.pixel_format)
    }

    fn start(&mut self) -> Result<(), SourceError> {
        self.set_state(SourceState::Starting);
        match self.connect() {
            Ok(()) => {
                self.ever_connected = true;
                self.backoff.reset();
                Ok(())
            }
            Err(ConnectError::Refused(message)) => Err(SourceError::Open {
                source_name: "camera".into(),
                message,
            }),
            Err(ConnectError::Unreachable(e)) => {
                // Not reachable now: keep trying in `next` (a camera powering up with the
                // vehicle); the service is not ready until frames arrive.
                tracing::warn!(error = %e, "camera not available yet; retrying with backoff");
                self.set_state(SourceState::Lost);
                self.next_attempt = Instant::now() + self.backoff.next_wait();
                Ok(())
            }
        }
    }

    fn next(&mut self, frame: &mut Frame) -> Result<Next, SourceError> {
        self.take_buffers_home();
        if self.conn.is_none() {
            let now = Instant::now();
            if now < self.next_attempt {
                std::thread::sleep((self.next_attempt - now).min(Duration::from_millis(100)));
                return Ok(Next::Nothing);
            }
            match self.connect() {
                Ok(()) => {
                    self.backoff.reset();
                    if self.ever_connected {
                        tracing::info!("camera back; acquisition resumed");
                    }
                    self.ever_connected = true;
                }
                Err(e) => {
                    tracing::warn!(error = %e, "camera reconnection failed");
                    self.set_state(SourceState::Lost);
                    self.next_attempt = Instant::now() + self.backoff.next_wait();
                    return Ok(Next::Nothing);
                }
            }
        }
        let timeout = Duration::from_secs_f64(self.cfg.frame_timeout_s);
        let Some(conn) = self.conn.as_mut() else {
            return Ok(Next::Nothing);
        };
        if conn.lost.load(Ordering::SeqCst) {
            self.lose("control channel lost");
            return Ok(Next::Nothing);
        }
        let Some(buffer) = conn.stream.timeout_pop_buffer(100_000) else {
            if conn.last_frame.elapsed() > timeout {
                let why = format!("no complete frame for {:.1} s", timeout.as_secs_f64());
                self.lose(&why);
            }
            return Ok(Next::Nothing);
        };
        if buffer.status() != BufferStatus::Success {
            let status = buffer.status();
            conn.stream.push_buffer(buffer);
            self.incomplete += 1;
            if let Some(m) = &self.metrics {
                m.inc_frames_incomplete();
            }
            tracing::debug!(?status, "incomplete frame dropped");
            if conn.last_frame.elapsed() > timeout {
                self.lose("only incomplete frames");
            }
            return Ok(Next::Nothing);
        }
        let (w, h) = (buffer.image_width(), buffer.image_height());
        let code = buffer.image_pixel_format();
        let format = PixelFormat::from_pfnc(code.raw());
        let (ptr, _) = buffer.data();
        let expected = format.and_then(|f| f.buffer_len(w.max(0) as u32, h.max(0) as u32).ok());
        let (Some(format), Some(len)) = (format, expected) else {
            conn.stream.push_buffer(buffer);
            return Err(SourceError::Stream {
                source_name: "camera".into(),
                message: format!(
                    "the camera sent a {w}×{h} frame in pixel format {:#010x}, which is not a raw mosaic format the engine reads{}",
                    code.raw(),
                    if code.raw() & 0x8000_0000 != 0 {
                        " (a vendor-specific code: LUCID's processed polarization formats use such codes)"
                    } else {
                        ""
                    }
                ),
            });
        };
        if ptr.is_null() || len > conn.payload {
            conn.stream.push_buffer(buffer);
            self.incomplete += 1;
            if let Some(m) = &self.metrics {
                m.inc_frames_incomplete();
            }
            return Ok(Next::Nothing);
        }
        conn.last_frame = Instant::now();
        conn.frames += 1;
        let exposure_us = conn.applied.exposure_us.and(self.exposure_us);
        frame.capture_time = super::capture_time(buffer.system_timestamp(), exposure_us);
        frame.arrival = Instant::now();
        frame.width = w as u32;
        frame.height = h as u32;
        frame.format = format;
        frame.device_timestamp_ns = Some(buffer.timestamp());
        frame.device_frame_id = Some(buffer.frame_id());
        frame.exposure_us = exposure_us;
        frame.gain_db = conn.applied.gain_db;
        if let Some((_, due)) = conn.temperature {
            if Instant::now() >= due {
                // One GVCP read every TEMPERATURE_PERIOD; a failed read keeps the last value.
                let last = conn.temperature.map_or(f64::NAN, |t| t.0);
                let t = conn.camera.float("DeviceTemperature").unwrap_or(last);
                conn.temperature = Some((t, Instant::now() + TEMPERATURE_PERIOD));
                if let Some(m) = &self.metrics {
                    m.set_camera_temperature_c(t);
                }
            }
        }
        frame.device_temperature_c = conn.temperature.map(|t| t.0);
        frame.attitude = None;
        frame.attitude_gap = None;
        frame.geometry = self.geometry;
        frame.lent = Some(Box::new(LentBuffer {
            buffer: Some(buffer),
            ptr,
            len,
            generation: conn.generation,
            home: self.home_tx.clone(),
        }));
        self.set_state(SourceState::Streaming);
        self.auto_expose(frame);
        Ok(Next::Frame)
    }

    fn stop(&mut self) {
        if let Some(conn) = self.conn.take() {
            let (completed, failures, underruns) = conn.stream.statistics();
            tracing::info!(
                frames = conn.frames,
                completed,
                failures,
                underruns,
                incomplete = self.incomplete,
                "camera acquisition stopped"
            );
        }
    }

    fn lends_buffers(&self) -> bool {
        true
    }

    fn metadata(&self) -> Vec<(String, String)> {
        self.metadata.clone()
    }

    fn attach_metrics(&mut self, metrics: Arc<Metrics>) {
        self.metrics = Some(metrics);
    }
}

/// A setting's value for the log, "unsupported" when the camera has no such feature.
fn shown<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "unsupported".to_string(), |v| v.to_string())
}
