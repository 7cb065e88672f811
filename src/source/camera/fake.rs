//! An in-process GigE Vision camera that looks like a PHX050S-P: aravis's fake camera,
//! speaking real GVCP and GVSP over a local address, with a GenICam description of a
//! 2448×2048 polarization sensor (Mono8, Mono12Packed, Mono12p, Mono16, ReverseX/ReverseY,
//! exposure, gain, frame rate) and image content from frames the caller supplies (rendered by
//! the simulator). For tests and benchmarks of the camera path without a camera.
//!
//! Like a LUCID camera out of the box, it ignores `AcquisitionFrameRate` while
//! `AcquisitionFrameRateEnable` is off, and starts with its own `ExposureAuto` and `GainAuto`
//! on. [`FakeOptions`] gives it more of LUCID's ways: only the `Polarize…` pixel format names
//! with LUCID's vendor PFNC codes in the stream, a preferred packet size, a
//! `DeviceTemperature`, an automatic exposure that cannot be turned off.

use crate::pixel::{PixelFormat, RawImage};
use crate::sim::read_out_into;
use aravis::{FakeCamera, GvFakeCamera};
use std::ffi::c_void;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Register addresses of aravis's fake camera (`arvfakecamera.h`), and the ones this device
/// adds in the free part of its register space.
mod reg {
    pub const WIDTH: u64 = 0x100;
    pub const HEIGHT: u64 = 0x104;
    pub const BINNING_H: u64 = 0x108;
    pub const BINNING_V: u64 = 0x10c;
    pub const GAIN: u64 = 0x110;
    pub const GAIN_AUTO: u64 = 0x114;
    pub const SENSOR_HEIGHT: u64 = 0x118;
    pub const SENSOR_WIDTH: u64 = 0x11c;
    pub const EXPOSURE_US: u64 = 0x120;
    pub const ACQUISITION: u64 = 0x124;
    pub const PIXEL_FORMAT: u64 = 0x128;
    pub const ACQUISITION_MODE: u64 = 0x12c;
    pub const OFFSET_X: u64 = 0x130;
    pub const OFFSET_Y: u64 = 0x134;
    pub const FRAME_PERIOD_US: u64 = 0x138;
    pub const TRIGGER_MODE: u64 = 0x300;
    pub const TRIGGER_SOURCE: u64 = 0x304;
    pub const TRIGGER_ACTIVATION: u64 = 0x308;
    pub const TRIGGER_SOFTWARE: u64 = 0x30c;
    pub const REVERSE_X: u64 = 0x400;
    pub const REVERSE_Y: u64 = 0x404;
    pub const FRAME_RATE_ENABLE: u64 = 0x408;
    pub const EXPOSURE_AUTO: u64 = 0x40c;
    pub const TEMPERATURE: u64 = 0x410;
    /// Where `AcquisitionFrameRate` writes while `AcquisitionFrameRateEnable` is off: a
    /// LUCID camera ignores the rate then, and so does this one.
    pub const FRAME_PERIOD_IGNORED: u64 = 0x414;
    // GigE Vision stream channel 0 (bootstrap registers).
    pub const SCPS: u64 = 0xd04;
    pub const SCPD: u64 = 0xd08;
    // GigE Vision bootstrap registers (strings).
    pub const MANUFACTURER: u64 = 0x48;
    pub const MODEL: u64 = 0x68;
    pub const VERSION: u64 = 0x88;
    pub const MANUFACTURER_INFO: u64 = 0xa8;
    pub const SERIAL: u64 = 0xd8;
    pub const USER_NAME: u64 = 0xe8;
}

/// The model name the device reports.
pub const MODEL: &str = "PHX050S-P";
/// The vendor name the device reports.
pub const VENDOR: &str = "Lucid Vision Labs";
/// The firmware version the device reports.
pub const FIRMWARE: &str = "1.65.0.0-fake";

/// Which names the device gives the raw mosaic formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FormatNaming {
    /// The generic GenICam names (`Mono8`, `Mono12p`, …) and codes.
    #[default]
    Generic,
    /// Only LUCID's names (`PolarizeMono8`, `PolarizeMono12p`, …) with their vendor codes,
    /// beside LUCID's processed polarization formats, as LUCID's polarization models do.
    Lucid,
}

/// How the simulated device differs from the plain description.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeOptions {
    /// The names and codes of its pixel formats.
    pub naming: FormatNaming,
    /// The stream packet size it starts with and prefers (`GevSCPSPacketSize`, bytes,
    /// 576–9000 in steps of 4); `None`: aravis's default.
    pub packet_size: Option<u32>,
    /// The temperature it reports as `DeviceTemperature`, °C; `None`: no such feature.
    pub temperature_c: Option<f64>,
    /// Whether its own `ExposureAuto` and `GainAuto` cannot be turned off (they offer only
    /// `Continuous`).
    pub camera_auto_stuck: bool,
}

impl Default for FakeOptions {
    fn default() -> Self {
        Self {
            naming: FormatNaming::Generic,
            packet_size: None,
            temperature_c: Some(41.5),
            camera_auto_stuck: false,
        }
    }
}

/// Processed formats a LUCID polarization camera offers beside the raw mosaic, with codes of
/// their own that are not raw mosaic codes.
const LUCID_PROCESSED: [(&str, u32); 3] = [
    ("PolarizedAngles_0d_45d_90d_135d_Mono8", 0x8120_0001),
    ("PolarizedDolpAolp_Mono8", 0x8110_0002),
    ("PolarizedStokes_S0_S1_S2_Mono12", 0x8130_0003),
];

/// The GenICam description of the device.
pub fn genicam_xml(sensor: (u32, u32)) -> String {
    genicam_xml_with(sensor, &FakeOptions::default())
}

/// The GenICam description of a device with `options`.
pub fn genicam_xml_with(sensor: (u32, u32), options: &FakeOptions) -> String {
    let mut x = String::new();
    let int_reg = |x: &mut String, name: &str, addr: u64, access: &str| {
        let _ = writeln!(
            x,
            "<IntReg Name=\"{name}\" NameSpace=\"Custom\"><Address>{addr:#x}</Address><Length>4</Length>\
             <AccessMode>{access}</AccessMode><pPort>Device</pPort><Sign>Unsigned</Sign>\
             <Endianess>BigEndian</Endianess></IntReg>"
        );
    };
    let string_reg = |x: &mut String, name: &str, addr: u64, len: u32| {
        let _ = writeln!(
            x,
            "<StringReg Name=\"{name}\" NameSpace=\"Standard\"><Address>{addr:#x}</Address>\
             <Length>{len}</Length><AccessMode>RO</AccessMode><pPort>Device</pPort></StringReg>"
        );
    };
    let integer = |x: &mut String, name: &str, reg: &str, min: i64, max: &str, inc: i64| {
        let _ = writeln!(
            x,
            "<Integer Name=\"{name}\" NameSpace=\"Standard\"><pValue>{reg}</pValue><Min>{min}</Min>{max}<Inc>{inc}</Inc></Integer>"
        );
    };
    let boolean = |x: &mut String, name: &str, reg: &str| {
        let _ = writeln!(
            x,
            "<Boolean Name=\"{name}\" NameSpace=\"Standard\"><pValue>{reg}</pValue><OnValue>1</OnValue><OffValue>0</OffValue></Boolean>"
        );
    };
    let enumeration = |x: &mut String, name: &str, reg: &str, entries: &[(&str, u32)]| {
        let _ = write!(x, "<Enumeration Name=\"{name}\" NameSpace=\"Standard\">");
        for (n, v) in entries {
            let _ = write!(
                x,
                "<EnumEntry Name=\"{n}\" NameSpace=\"Standard\"><Value>{v}</Value></EnumEntry>"
            );
        }
        let _ = writeln!(x, "<pValue>{reg}</pValue></Enumeration>");
    };
    let command = |x: &mut String, name: &str, reg: &str, value: u32| {
        let _ = writeln!(
            x,
            "<Command Name=\"{name}\" NameSpace=\"Standard\"><pValue>{reg}</pValue><CommandValue>{value}</CommandValue></Command>"
        );
    };
    let float = |x: &mut String,
                 name: &str,
                 conv: &str,
                 min: f64,
                 max: f64,
                 to: &str,
                 from: &str,
                 reg: &str| {
        let _ = writeln!(
            x,
            "<Float Name=\"{name}\" NameSpace=\"Standard\"><pValue>{conv}</pValue><Min>{min}</Min><Max>{max}</Max></Float>\n\
             <Converter Name=\"{conv}\" NameSpace=\"Custom\"><FormulaTo>{to}</FormulaTo><FormulaFrom>{from}</FormulaFrom><pValue>{reg}</pValue></Converter>"
        );
    };

    x.push_str(
        "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<RegisterDescription ModelName=\"PHX050S-P\" \
         VendorName=\"Lucid\" StandardNameSpace=\"None\" SchemaMajorVersion=\"1\" SchemaMinorVersion=\"0\" \
         SchemaSubMinorVersion=\"1\" MajorVersion=\"1\" MinorVersion=\"0\" SubMinorVersion=\"0\" \
         ToolTip=\"Simulated PHX050S-P polarization camera\" ProductGuid=\"0\" VersionGuid=\"0\" \
         xmlns=\"http://www.genicam.org/GenApi/Version_1_0\">\n\
         <Category Name=\"Root\" NameSpace=\"Standard\"><pFeature>DeviceControl</pFeature>\
         <pFeature>ImageFormatControl</pFeature><pFeature>AcquisitionControl</pFeature>\
         <pFeature>AnalogControl</pFeature><pFeature>TransportLayerControl</pFeature></Category>\n\
         <Category Name=\"DeviceControl\" NameSpace=\"Standard\"><pFeature>DeviceVendorName</pFeature>\
         <pFeature>DeviceModelName</pFeature><pFeature>DeviceManufacturerInfo</pFeature>\
         <pFeature>DeviceSerialNumber</pFeature><pFeature>DeviceUserID</pFeature>\
         <pFeature>DeviceFirmwareVersion</pFeature></Category>\n",
    );
    string_reg(&mut x, "DeviceVendorName", reg::MANUFACTURER, 32);
    string_reg(&mut x, "DeviceModelName", reg::MODEL, 32);
    string_reg(&mut x, "DeviceManufacturerInfo", reg::MANUFACTURER_INFO, 48);
    string_reg(&mut x, "DeviceSerialNumber", reg::SERIAL, 16);
    string_reg(&mut x, "DeviceUserID", reg::USER_NAME, 16);
    string_reg(&mut x, "DeviceFirmwareVersion", reg::VERSION, 32);

    x.push_str(
        "<Category Name=\"ImageFormatControl\" NameSpace=\"Standard\"><pFeature>SensorWidth</pFeature>\
         <pFeature>SensorHeight</pFeature><pFeature>Width</pFeature><pFeature>Height</pFeature>\
         <pFeature>OffsetX</pFeature><pFeature>OffsetY</pFeature><pFeature>PixelFormat</pFeature>\
         <pFeature>ReverseX</pFeature><pFeature>ReverseY</pFeature></Category>\n",
    );
    let _ = writeln!(
        x,
        "<Integer Name=\"SensorWidth\" NameSpace=\"Standard\"><pValue>SensorWidthRegister</pValue></Integer>\n\
         <Integer Name=\"SensorHeight\" NameSpace=\"Standard\"><pValue>SensorHeightRegister</pValue></Integer>"
    );
    int_reg(&mut x, "SensorWidthRegister", reg::SENSOR_WIDTH, "RO");
    int_reg(&mut x, "SensorHeightRegister", reg::SENSOR_HEIGHT, "RO");
    let (sw, sh) = sensor;
    integer(
        &mut x,
        "Width",
        "WidthRegister",
        8,
        &format!("<Max>{sw}</Max>"),
        2,
    );
    integer(
        &mut x,
        "Height",
        "HeightRegister",
        8,
        &format!("<Max>{sh}</Max>"),
        2,
    );
    integer(
        &mut x,
        "OffsetX",
        "OffsetXRegister",
        0,
        &format!("<Max>{}</Max>", sw - 8),
        2,
    );
    integer(
        &mut x,
        "OffsetY",
        "OffsetYRegister",
        0,
        &format!("<Max>{}</Max>", sh - 8),
        2,
    );
    integer(
        &mut x,
        "BinningHorizontal",
        "BinningHorizontalRegister",
        1,
        "<Max>1</Max>",
        1,
    );
    integer(
        &mut x,
        "BinningVertical",
        "BinningVerticalRegister",
        1,
        "<Max>1</Max>",
        1,
    );
    int_reg(&mut x, "WidthRegister", reg::WIDTH, "RW");
    int_reg(&mut x, "HeightRegister", reg::HEIGHT, "RW");
    int_reg(&mut x, "OffsetXRegister", reg::OFFSET_X, "RW");
    int_reg(&mut x, "OffsetYRegister", reg::OFFSET_Y, "RW");
    int_reg(&mut x, "BinningHorizontalRegister", reg::BINNING_H, "RW");
    int_reg(&mut x, "BinningVerticalRegister", reg::BINNING_V, "RW");
    let raw = [
        PixelFormat::Mono8,
        PixelFormat::Mono12Packed,
        PixelFormat::Mono12p,
        PixelFormat::Mono16,
    ];
    let formats: Vec<(&str, u32)> = match options.naming {
        FormatNaming::Generic => raw.iter().map(|f| (f.name(), f.pfnc())).collect(),
        FormatNaming::Lucid => raw
            .iter()
            .map(|f| (f.lucid_name(), f.lucid_pfnc()))
            .chain(LUCID_PROCESSED)
            .collect(),
    };
    enumeration(&mut x, "PixelFormat", "PixelFormatRegister", &formats);
    int_reg(&mut x, "PixelFormatRegister", reg::PIXEL_FORMAT, "RW");
    boolean(&mut x, "ReverseX", "ReverseXRegister");
    boolean(&mut x, "ReverseY", "ReverseYRegister");
    int_reg(&mut x, "ReverseXRegister", reg::REVERSE_X, "RW");
    int_reg(&mut x, "ReverseYRegister", reg::REVERSE_Y, "RW");

    x.push_str(
        "<Category Name=\"AcquisitionControl\" NameSpace=\"Standard\"><pFeature>AcquisitionMode</pFeature>\
         <pFeature>AcquisitionStart</pFeature><pFeature>AcquisitionStop</pFeature>\
         <pFeature>AcquisitionFrameRate</pFeature><pFeature>AcquisitionFrameRateEnable</pFeature>\
         <pFeature>ExposureTime</pFeature><pFeature>ExposureAuto</pFeature></Category>\n",
    );
    command(&mut x, "AcquisitionStart", "AcquisitionCommandRegister", 1);
    command(&mut x, "AcquisitionStop", "AcquisitionCommandRegister", 0);
    int_reg(&mut x, "AcquisitionCommandRegister", reg::ACQUISITION, "WO");
    enumeration(
        &mut x,
        "AcquisitionMode",
        "AcquisitionModeRegister",
        &[("Continuous", 1), ("SingleFrame", 2), ("MultiFrame", 3)],
    );
    int_reg(
        &mut x,
        "AcquisitionModeRegister",
        reg::ACQUISITION_MODE,
        "RW",
    );
    float(
        &mut x,
        "AcquisitionFrameRate",
        "AcquisitionFrameRateConverter",
        0.1,
        30.0,
        "(1000000 / FROM)",
        "(1000000 / TO)",
        "AcquisitionFramePeriodRegister",
    );
    // While AcquisitionFrameRateEnable is off, a written rate lands in a register the
    // device does not use, as on a LUCID camera (it ignores the rate then).
    let _ = writeln!(
        x,
        "<IntReg Name=\"AcquisitionFramePeriodRegister\" NameSpace=\"Custom\"><Address>{:#x}</Address>\
         <pAddress>FramePeriodRedirect</pAddress><Length>4</Length><AccessMode>RW</AccessMode>\
         <pPort>Device</pPort><Cachable>NoCache</Cachable><Sign>Unsigned</Sign>\
         <Endianess>BigEndian</Endianess></IntReg>\n\
         <IntSwissKnife Name=\"FramePeriodRedirect\" NameSpace=\"Custom\">\
         <pVariable Name=\"ENABLE\">FrameRateEnableRegister</pVariable>\
         <Formula>(ENABLE = 0) * {}</Formula></IntSwissKnife>",
        reg::FRAME_PERIOD_US,
        reg::FRAME_PERIOD_IGNORED - reg::FRAME_PERIOD_US
    );
    boolean(
        &mut x,
        "AcquisitionFrameRateEnable",
        "FrameRateEnableRegister",
    );
    int_reg(
        &mut x,
        "FrameRateEnableRegister",
        reg::FRAME_RATE_ENABLE,
        "RW",
    );
    enumeration(
        &mut x,
        "TriggerSelector",
        "TriggerSelectorInteger",
        &[("FrameStart", 0)],
    );
    x.push_str("<Integer Name=\"TriggerSelectorInteger\" NameSpace=\"Custom\"><Value>0</Value></Integer>\n");
    enumeration(
        &mut x,
        "TriggerMode",
        "TriggerModeRegister",
        &[("Off", 0), ("On", 1)],
    );
    int_reg(&mut x, "TriggerModeRegister", reg::TRIGGER_MODE, "RW");
    enumeration(
        &mut x,
        "TriggerSource",
        "TriggerSourceRegister",
        &[("Line0", 0), ("Software", 1)],
    );
    int_reg(&mut x, "TriggerSourceRegister", reg::TRIGGER_SOURCE, "RW");
    enumeration(
        &mut x,
        "TriggerActivation",
        "TriggerActivationRegister",
        &[("RisingEdge", 0)],
    );
    int_reg(
        &mut x,
        "TriggerActivationRegister",
        reg::TRIGGER_ACTIVATION,
        "RW",
    );
    command(&mut x, "TriggerSoftware", "TriggerSoftwareRegister", 1);
    int_reg(
        &mut x,
        "TriggerSoftwareRegister",
        reg::TRIGGER_SOFTWARE,
        "WO",
    );
    float(
        &mut x,
        "ExposureTime",
        "ExposureTimeConverter",
        20.0,
        10_000_000.0,
        "FROM",
        "TO",
        "ExposureTimeRegister",
    );
    int_reg(&mut x, "ExposureTimeRegister", reg::EXPOSURE_US, "RW");
    let exposure_auto: &[(&str, u32)] = if options.camera_auto_stuck {
        &[("Continuous", 2)]
    } else {
        &[("Off", 0), ("Continuous", 2)]
    };
    enumeration(
        &mut x,
        "ExposureAuto",
        "ExposureAutoRegister",
        exposure_auto,
    );
    int_reg(&mut x, "ExposureAutoRegister", reg::EXPOSURE_AUTO, "RW");

    x.push_str(
        "<Category Name=\"AnalogControl\" NameSpace=\"Standard\"><pFeature>Gain</pFeature>\
         <pFeature>GainAuto</pFeature></Category>\n",
    );
    // Gain in dB, stored in tenths of a dB.
    float(
        &mut x,
        "Gain",
        "GainConverter",
        0.0,
        48.0,
        "(FROM * 10)",
        "(TO / 10)",
        "GainRegister",
    );
    int_reg(&mut x, "GainRegister", reg::GAIN, "RW");
    let gain_auto: &[(&str, u32)] = if options.camera_auto_stuck {
        &[("Continuous", 2)]
    } else {
        &[("Off", 1), ("Continuous", 2)]
    };
    enumeration(&mut x, "GainAuto", "GainAutoRegister", gain_auto);
    int_reg(&mut x, "GainAutoRegister", reg::GAIN_AUTO, "RW");

    if options.temperature_c.is_some() {
        // Tenths of a degree Celsius, signed.
        float(
            &mut x,
            "DeviceTemperature",
            "DeviceTemperatureConverter",
            -60.0,
            150.0,
            "(FROM * 10)",
            "(TO / 10)",
            "DeviceTemperatureRegister",
        );
        let _ = writeln!(
            x,
            "<IntReg Name=\"DeviceTemperatureRegister\" NameSpace=\"Custom\"><Address>{:#x}</Address>\
             <Length>4</Length><AccessMode>RO</AccessMode><pPort>Device</pPort><Cachable>NoCache</Cachable>\
             <Sign>Signed</Sign><Endianess>BigEndian</Endianess></IntReg>",
            reg::TEMPERATURE
        );
    }
    // Stream channel 0: packet size (with the device's range and step) and inter-packet
    // delay, in timestamp ticks.
    let _ = writeln!(
        x,
        "<Integer Name=\"GevSCPSPacketSize\" NameSpace=\"Standard\"><pValue>GevSCPSPacketSizeReg</pValue>\
         <Min>576</Min><Max>9000</Max><Inc>4</Inc></Integer>\n\
         <MaskedIntReg Name=\"GevSCPSPacketSizeReg\" NameSpace=\"Custom\"><Address>{:#x}</Address><Length>4</Length>\
         <AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>NoCache</Cachable><LSB>31</LSB><MSB>16</MSB>\
         <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></MaskedIntReg>\n\
         <Integer Name=\"GevSCPD\" NameSpace=\"Standard\"><pValue>GevSCPDReg</pValue><Min>0</Min>\
         <Max>100000000</Max><Inc>1</Inc></Integer>",
        reg::SCPS
    );
    int_reg(&mut x, "GevSCPDReg", reg::SCPD, "RW");

    x.push_str(
        "<Category Name=\"TransportLayerControl\" NameSpace=\"Standard\"><pFeature>PayloadSize</pFeature></Category>\n\
         <IntSwissKnife Name=\"PayloadSize\" NameSpace=\"Standard\"><pVariable Name=\"WIDTH\">Width</pVariable>\
         <pVariable Name=\"HEIGHT\">Height</pVariable><pVariable Name=\"PIXELFORMAT\">PixelFormat</pVariable>\
         <Formula>WIDTH * HEIGHT * ((PIXELFORMAT&gt;&gt;16)&amp;0xFF) / 8</Formula></IntSwissKnife>\n\
         <Integer Name=\"TLParamsLocked\"><Visibility>Invisible</Visibility><Value>0</Value><Min>0</Min><Max>1</Max></Integer>\n\
         <Port Name=\"Device\" NameSpace=\"Standard\"></Port>\n</RegisterDescription>\n",
    );
    x
}

/// What the fill callback serves.
struct Content {
    frames: Vec<RawImage>,
    /// The exposure the frames were rendered at: a different exposure scales them (linear
    /// sensor, clipped at full scale). None: served as they are.
    reference_exposure_us: Option<f64>,
}

struct Shared {
    content: Mutex<Content>,
    served: AtomicU64,
    registers: Mutex<Option<FakeCamera>>,
}

/// A running simulated PHX050S-P on a local address.
pub struct FakePhx050s {
    gv: GvFakeCamera,
    camera: FakeCamera,
    shared: Arc<Shared>,
    _xml: tempfile::TempPath,
    serial: String,
    address: String,
}

/// Errors of starting the simulated camera.
#[derive(Debug, thiserror::Error)]
pub enum FakeCameraError {
    /// The GenICam description could not be written.
    #[error("fake camera GenICam file: {0}")]
    Xml(std::io::Error),
    /// aravis did not start the device (the GVCP port in use?).
    #[error("fake camera on {address}: {message}")]
    Start {
        /// The address.
        address: String,
        /// Why.
        message: String,
    },
}

fn write_string(camera: &FakeCamera, addr: u64, value: &str, len: usize) {
    let mut bytes = value.as_bytes().to_vec();
    bytes.truncate(len - 1);
    bytes.resize(len, 0);
    for (i, chunk) in bytes.chunks(4).enumerate() {
        let mut word = [0u8; 4];
        word[..chunk.len()].copy_from_slice(chunk);
        camera.write_register(addr as u32 + 4 * i as u32, u32::from_be_bytes(word));
    }
}

unsafe extern "C" fn fill(
    buffer: *mut aravis_sys::ArvBuffer,
    data: *mut c_void,
    exposure_us: u32,
    _gain: u32,
    pixel_format: aravis_sys::ArvPixelFormat,
) {
    if buffer.is_null() || data.is_null() {
        return;
    }
    // SAFETY: `data` is the `Shared` the device was given; it outlives the device, which is
    // stopped before it is freed.
    let shared = unsafe { &*(data as *const Shared) };
    let mut size = 0usize;
    // SAFETY: `buffer` is the device's live buffer for this frame.
    let (ptr, w, h) = unsafe {
        (
            aravis_sys::arv_buffer_get_data(buffer, &mut size),
            aravis_sys::arv_buffer_get_image_width(buffer).max(0) as u32,
            aravis_sys::arv_buffer_get_image_height(buffer).max(0) as u32,
        )
    };
    let Some(format) = PixelFormat::from_pfnc(pixel_format) else {
        return;
    };
    let Ok(len) = format.buffer_len(w, h) else {
        return;
    };
    if ptr.is_null() {
        return;
    }
    // SAFETY: the device sized its buffer for the payload of the current width, height and
    // pixel format, which is `len`.
    let out = unsafe { std::slice::from_raw_parts_mut(ptr, len) };
    let regs = shared.registers.lock().ok().and_then(|c| c.clone());
    let read = |addr: u64| {
        regs.as_ref()
            .and_then(|c| c.read_register(addr as u32))
            .unwrap_or(0)
    };
    let (ox, oy, rx, ry) = (
        read(reg::OFFSET_X),
        read(reg::OFFSET_Y),
        read(reg::REVERSE_X) != 0,
        read(reg::REVERSE_Y) != 0,
    );
    let n = shared.served.fetch_add(1, Ordering::SeqCst);
    let Ok(content) = shared.content.lock() else {
        return;
    };
    let Some(img) = (!content.frames.is_empty())
        .then(|| &content.frames[(n % content.frames.len() as u64) as usize])
    else {
        out.fill(0);
        return;
    };
    // The sensor image, mirrored and cropped as the camera's registers say.
    let readout = crate::measure::Readout {
        sensor_width: img.width,
        sensor_height: img.height,
        offset_x: ox,
        offset_y: oy,
        reverse_x: rx,
        reverse_y: ry,
    };
    if img.format != format || read_out_into(img, &readout, w, h, out).is_err() {
        out.fill(0);
        return;
    }
    if let (Some(reference), PixelFormat::Mono8) = (content.reference_exposure_us, format) {
        let k = f64::from(exposure_us) / reference;
        if (k - 1.0).abs() > 1e-9 {
            let lut: Vec<u8> = (0..256)
                .map(|v| (f64::from(v) * k).round().min(255.0) as u8)
                .collect();
            for v in out.iter_mut() {
                *v = lut[*v as usize];
            }
        }
    }
}

impl FakePhx050s {
    /// Starts a simulated PHX050S-P with serial `serial` on `address` (e.g. "127.0.0.1"),
    /// serving `frames` in turn (each of the full 2448×2048 sensor, or of `sensor` when the
    /// frames are smaller: a reduced sensor for quick tests).
    pub fn start(
        address: &str,
        serial: &str,
        frames: Vec<RawImage>,
    ) -> Result<Self, FakeCameraError> {
        Self::start_with(address, serial, frames, &FakeOptions::default())
    }

    /// As [`FakePhx050s::start`], for a device that differs as `options` say.
    pub fn start_with(
        address: &str,
        serial: &str,
        frames: Vec<RawImage>,
        options: &FakeOptions,
    ) -> Result<Self, FakeCameraError> {
        let sensor = frames
            .first()
            .map(|f| (f.width, f.height))
            .unwrap_or((2448, 2048));
        let mut file = tempfile::Builder::new()
            .prefix("skycompass-phx050s-")
            .suffix(".xml")
            .tempfile()
            .map_err(FakeCameraError::Xml)?;
        use std::io::Write;
        file.write_all(genicam_xml_with(sensor, options).as_bytes())
            .map_err(FakeCameraError::Xml)?;
        let xml = file.into_temp_path();
        let path = xml.to_string_lossy().into_owned();
        let gv = GvFakeCamera::new_full(Some(address), Some(serial), Some(&path));
        let start_err = |message: &str| FakeCameraError::Start {
            address: address.into(),
            message: message.into(),
        };
        if !gv.is_running() {
            return Err(start_err(
                "not listening (is another GigE Vision device on this address?)",
            ));
        }
        let camera = gv
            .fake_camera()
            .ok_or_else(|| start_err("no device behind the GigE Vision front end"))?;
        for (addr, v) in [
            (reg::SENSOR_WIDTH, sensor.0),
            (reg::SENSOR_HEIGHT, sensor.1),
            (reg::WIDTH, sensor.0),
            (reg::HEIGHT, sensor.1),
            (reg::FRAME_PERIOD_US, (1e6 / 22.0) as u32),
            (reg::REVERSE_X, 0),
            (reg::REVERSE_Y, 0),
            // As a LUCID camera out of the box: the rate not enabled, its own auto-exposure
            // and auto-gain on.
            (reg::FRAME_RATE_ENABLE, 0),
            (reg::EXPOSURE_AUTO, 2),
            (reg::GAIN_AUTO, 2),
            (reg::GAIN, 0),
            (reg::SCPD, 0),
        ] {
            camera.write_register(addr as u32, v);
        }
        if let Some(size) = options.packet_size {
            camera.write_register(reg::SCPS as u32, size & 0xffff);
        }
        if let Some(t) = options.temperature_c {
            camera.write_register(reg::TEMPERATURE as u32, (t * 10.0).round() as i32 as u32);
        }
        write_string(&camera, reg::MANUFACTURER, VENDOR, 32);
        write_string(&camera, reg::MODEL, MODEL, 32);
        write_string(&camera, reg::VERSION, FIRMWARE, 32);
        write_string(
            &camera,
            reg::MANUFACTURER_INFO,
            "skycompass simulated sky",
            48,
        );
        write_string(&camera, reg::USER_NAME, "", 16);
        let shared = Arc::new(Shared {
            content: Mutex::new(Content {
                frames,
                reference_exposure_us: None,
            }),
            served: AtomicU64::new(0),
            registers: Mutex::new(Some(camera.clone())),
        });
        // SAFETY: the callback reads `shared` through the pointer; `Drop` removes the callback
        // and stops the device before the last `Arc` goes.
        unsafe {
            aravis_sys::arv_fake_camera_set_fill_pattern(
                aravis::glib::translate::ToGlibPtr::to_glib_none(&camera).0,
                Some(fill),
                Arc::as_ptr(&shared) as *mut c_void,
            );
        }
        Ok(Self {
            gv,
            camera,
            shared,
            _xml: xml,
            serial: serial.into(),
            address: address.into(),
        })
    }

    /// The serial number it reports.
    pub fn serial(&self) -> &str {
        &self.serial
    }

    /// The address it listens on.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// Frames filled so far (sent, whether or not the receiver got every packet).
    pub fn frames_served(&self) -> u64 {
        self.shared.served.load(Ordering::SeqCst)
    }

    /// Replaces the frames it serves.
    pub fn set_frames(&self, frames: Vec<RawImage>) {
        if let Ok(mut c) = self.shared.content.lock() {
            c.frames = frames;
        }
    }

    /// Makes exposure matter: the frames were rendered at `exposure_us`, and other exposures
    /// scale them (8-bit frames only).
    pub fn set_reference_exposure(&self, exposure_us: Option<f64>) {
        if let Ok(mut c) = self.shared.content.lock() {
            c.reference_exposure_us = exposure_us;
        }
    }

    /// Sets the device's readout mirroring (ReverseX / ReverseY, for 8- and 16-bit formats):
    /// the frames it serves are the sensor's images, mirrored accordingly.
    pub fn set_reverse(&self, x: bool, y: bool) {
        self.camera
            .write_register(reg::REVERSE_X as u32, u32::from(x));
        self.camera
            .write_register(reg::REVERSE_Y as u32, u32::from(y));
    }

    /// Sets the user-defined name the device reports.
    pub fn set_user_id(&self, name: &str) {
        write_string(&self.camera, reg::USER_NAME, name, 16);
    }

    /// The exposure time the receiver last set, µs.
    pub fn exposure_us(&self) -> u32 {
        self.camera
            .read_register(reg::EXPOSURE_US as u32)
            .unwrap_or(0)
    }

    /// The frame period the device runs at, µs (what a frame-rate setting changed).
    pub fn frame_period_us(&self) -> u32 {
        self.camera
            .read_register(reg::FRAME_PERIOD_US as u32)
            .unwrap_or(0)
    }

    /// Its own `ExposureAuto` and `GainAuto` register values (0 and 1 are off).
    pub fn camera_auto(&self) -> (u32, u32) {
        let read = |r: u64| self.camera.read_register(r as u32).unwrap_or(u32::MAX);
        (read(reg::EXPOSURE_AUTO), read(reg::GAIN_AUTO))
    }

    /// The stream packet size it sends, bytes (`GevSCPSPacketSize`).
    pub fn packet_size(&self) -> u32 {
        self.camera.read_register(reg::SCPS as u32).unwrap_or(0) & 0xffff
    }

    /// The inter-packet delay it was given (`GevSCPD`), timestamp ticks.
    pub fn packet_delay_ticks(&self) -> u32 {
        self.camera.read_register(reg::SCPD as u32).unwrap_or(0)
    }

    /// Sets the temperature it reports (`DeviceTemperature`, when it has the feature), °C.
    pub fn set_temperature(&self, celsius: f64) {
        self.camera.write_register(
            reg::TEMPERATURE as u32,
            (celsius * 10.0).round() as i32 as u32,
        );
    }

    /// Loses this fraction of stream packets (0 to 1), as a bad link would.
    pub fn set_lost_packet_ratio(&self, ratio: f64) {
        self.gv.set_gvsp_lost_ratio(ratio.clamp(0.0, 1.0));
    }
}

impl Drop for FakePhx050s {
    fn drop(&mut self) {
        // SAFETY: back to aravis's own pattern, so the callback no longer sees `shared`.
        unsafe {
            aravis_sys::arv_fake_camera_set_fill_pattern(
                aravis::glib::translate::ToGlibPtr::to_glib_none(&self.camera).0,
                None,
                std::ptr::null_mut(),
            );
        }
        if let Ok(mut o) = self.shared.registers.lock() {
            *o = None;
        }
    }
}
