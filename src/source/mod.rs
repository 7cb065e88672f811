//! Frame sources behind one trait: the simulator, the replay of a recording and the GigE
//! Vision camera. A source fills frames handed to it from the pipeline's pool, so that image
//! memory is reused from frame to frame; the camera lends its own stream buffers instead,
//! which go back to the stream when the frame is released.

pub mod camera;
pub mod replay;
pub mod simulator;

pub use crate::geometry::attitude::Attitude;
use crate::pixel::{PixelError, PixelFormat, RawFrame};
use chrono::{DateTime, Utc};
use std::time::{Duration, Instant};

/// Longest a source blocks in one call to [`FrameSource::next`] while it waits for a frame's
/// time, so that a stop request is seen within it.
pub const WAIT_SLICE: Duration = Duration::from_millis(100);

/// Sleeps toward `due` for at most [`WAIT_SLICE`]; true once `due` has come.
pub fn wait_until(due: Instant) -> bool {
    let now = Instant::now();
    if due <= now {
        return true;
    }
    let left = due - now;
    std::thread::sleep(left.min(WAIT_SLICE));
    left <= WAIT_SLICE
}

/// Pixel memory a source lends to a frame instead of copying into it (a camera's stream
/// buffer). Dropping it gives the memory back to its owner.
pub trait LentBytes: Send {
    /// The lent bytes.
    fn bytes(&self) -> &[u8];
}

/// The geometry and readout of the frames a source delivers, when the source knows it better
/// than the configuration (a camera reports its region of interest and mirroring).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SourceGeometry {
    /// Frame width, raw pixels.
    pub width: u32,
    /// Frame height, raw pixels.
    pub height: u32,
    /// How the frame maps onto the full sensor: ROI and mirroring.
    pub readout: crate::measure::Readout,
}

impl std::fmt::Display for SourceGeometry {
    /// `WxH+X+Y` on the full sensor, with `mirrored x`/`y` when the readout is.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = &self.readout;
        write!(
            f,
            "{}x{}+{}+{}",
            self.width, self.height, r.offset_x, r.offset_y
        )?;
        if r.reverse_x {
            f.write_str(" mirrored x")?;
        }
        if r.reverse_y {
            f.write_str(" mirrored y")?;
        }
        Ok(())
    }
}

/// One raw frame travelling through the pipeline. Its pixel buffer is reused.
pub struct Frame {
    /// Sequence number assigned by the pipeline (0, 1, 2, … in arrival order).
    pub index: u64,
    /// Capture time: the source's own UTC stamp, or the host clock at arrival.
    pub capture_time: DateTime<Utc>,
    /// Host monotonic time at arrival, for latency.
    pub arrival: Instant,
    /// Width in raw pixels.
    pub width: u32,
    /// Height in raw pixels.
    pub height: u32,
    /// Pixel format of `data`.
    pub format: PixelFormat,
    /// The raw mosaic bytes (unless `lent` holds them).
    pub data: Vec<u8>,
    /// Pixel memory lent by the source; when present it holds the mosaic instead of `data`.
    pub lent: Option<Box<dyn LentBytes>>,
    /// Exposure time, µs, when the source knows it.
    pub exposure_us: Option<f64>,
    /// Analog gain, dB, when the source knows it.
    pub gain_db: Option<f64>,
    /// The camera's own timestamp, ns.
    pub device_timestamp_ns: Option<u64>,
    /// The camera's frame counter (gaps mean frames the camera sent that did not arrive).
    pub device_frame_id: Option<u64>,
    /// The camera's last reported `DeviceTemperature`, °C.
    pub device_temperature_c: Option<f64>,
    /// The attitude reference at this frame's capture time, when the source carries one.
    pub attitude: Option<Attitude>,
    /// Why `attitude` is missing although the source carries an attitude reference (a
    /// recording with `/ins/imu` but no samples either side of this frame).
    pub attitude_gap: Option<String>,
    /// Region of interest and mirroring, when the source reports them (a camera); `None`
    /// means the configuration's `[sensor]`.
    pub geometry: Option<SourceGeometry>,
}

impl Frame {
    /// An empty frame whose buffer can hold `capacity` bytes without reallocating.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            index: 0,
            capture_time: DateTime::<Utc>::UNIX_EPOCH,
            arrival: Instant::now(),
            width: 0,
            height: 0,
            format: PixelFormat::Mono8,
            data: Vec::with_capacity(capacity),
            lent: None,
            exposure_us: None,
            gain_db: None,
            device_timestamp_ns: None,
            device_frame_id: None,
            device_temperature_c: None,
            attitude: None,
            attitude_gap: None,
            geometry: None,
        }
    }

    /// Fills the frame from pixel bytes, reusing the buffer.
    pub fn fill(&mut self, width: u32, height: u32, format: PixelFormat, bytes: &[u8]) {
        self.lent = None;
        self.width = width;
        self.height = height;
        self.format = format;
        self.data.clear();
        self.data.extend_from_slice(bytes);
    }

    /// The mosaic bytes, lent or owned.
    pub fn bytes(&self) -> &[u8] {
        match &self.lent {
            Some(l) => l.bytes(),
            None => &self.data,
        }
    }

    /// Gives lent pixel memory back to its owner.
    pub fn release(&mut self) {
        self.lent = None;
    }

    /// The mosaic bytes as an owned vector: taken from `data`, or copied from lent memory
    /// (which is then released).
    pub fn take_bytes(&mut self) -> Vec<u8> {
        match self.lent.take() {
            Some(l) => l.bytes().to_vec(),
            None => std::mem::take(&mut self.data),
        }
    }

    /// The frame as a validated raw mosaic.
    pub fn raw(&self) -> Result<RawFrame<'_>, PixelError> {
        RawFrame::new(self.width, self.height, self.format, self.bytes())
    }
}

/// What a source produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// The frame was filled.
    Frame,
    /// No frame this time (a timeout, a frame the camera delivered incomplete); try again.
    Nothing,
    /// The stream has ended (a replay without looping reached its end).
    EndOfStream,
}

/// Errors of a frame source.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The source could not be opened or configured.
    #[error("{source_name}: {message}")]
    Open {
        /// The source.
        source_name: String,
        /// Why.
        message: String,
    },
    /// The source failed while streaming.
    #[error("{source_name}: {message}")]
    Stream {
        /// The source.
        source_name: String,
        /// Why.
        message: String,
    },
}

/// A producer of raw frames: `start`, then `next` until it reports the end, then `stop`.
pub trait FrameSource: Send {
    /// A short description for logs and metrics (kind and what it reads).
    fn describe(&self) -> String;
    /// Opens and starts the stream.
    fn start(&mut self) -> Result<(), SourceError>;
    /// Fills `frame` with the next frame, waiting as long as the source's pacing requires.
    fn next(&mut self, frame: &mut Frame) -> Result<Next, SourceError>;
    /// Stops the stream and releases what it holds.
    fn stop(&mut self);
    /// Whether the pipeline drops the oldest waiting frame when processing falls behind (a
    /// live source: the camera, a paced replay or simulation) rather than making the source
    /// wait (a replay as fast as possible, which must not lose frames).
    fn is_live(&self) -> bool {
        true
    }
    /// Whether the source lends its own pixel memory to frames (then the pool's frames need
    /// no image buffers of their own).
    fn lends_buffers(&self) -> bool {
        false
    }
    /// Metadata worth logging and recording (model, serial, firmware, applied settings),
    /// known after `start`.
    fn metadata(&self) -> Vec<(String, String)> {
        Vec::new()
    }
    /// Hands the source the daemon's metrics, before `start`, so that it can count what it
    /// drops and show its state.
    fn attach_metrics(&mut self, metrics: std::sync::Arc<crate::service::metrics::Metrics>) {
        let _ = metrics;
    }
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Frame")
            .field("index", &self.index)
            .field("capture_time", &self.capture_time)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("format", &self.format)
            .field("bytes", &self.bytes().len())
            .field("lent", &self.lent.is_some())
            .finish_non_exhaustive()
    }
}
