//! The network path to a GigE Vision camera: the interface and MTU the kernel uses to reach
//! it, the stream packet size that fits that path, and the frame rate the link can carry.
//!
//! aravis's packet-size negotiation can settle on a packet larger than the path MTU (its
//! test packets are fragmented and reassembled like any other), and a fragmented stream is
//! several times slower. So a negotiated size is checked against the kernel's MTU for the
//! route to the camera and clamped to it.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};

/// IPv4, UDP and GVSP headers in every stream packet: `GevSCPSPacketSize` counts them, the
/// image data in a packet is the rest.
pub const GVSP_OVERHEAD: u32 = 20 + 8 + 8;

/// What an Ethernet frame costs on the wire beyond its IP packet: header 14, FCS 4,
/// preamble 8, inter-frame gap 12 bytes.
pub const ETHERNET_WIRE_OVERHEAD: u32 = 14 + 4 + 8 + 12;

/// The smallest MTU at which a link counts as carrying jumbo frames.
pub const JUMBO_MTU: u32 = 8000;

/// The kernel's path to a camera.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Path {
    /// The local interface the route to the camera leaves by (`eth0`, `lo`, …).
    pub interface: Option<String>,
    /// The local address on it.
    pub local: Option<Ipv4Addr>,
    /// The MTU of the route to the camera, bytes (the kernel's `IP_MTU`, else the
    /// interface's).
    pub mtu: Option<u32>,
    /// The interface's link speed, Mb/s, where the driver reports one (not for loopback or
    /// virtual links).
    pub speed_mbps: Option<u32>,
}

/// Asks the kernel how it reaches `camera`: the route's interface, MTU and link speed. What
/// it cannot tell is left `None`.
pub fn path_to(camera: Ipv4Addr) -> Path {
    let mut path = Path::default();
    // A connected UDP socket makes the kernel pick the route; nothing is sent.
    let Ok(socket) = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0)) else {
        return path;
    };
    if socket
        .connect(SocketAddrV4::new(camera, crate::source::camera::GVCP_PORT))
        .is_err()
    {
        return path;
    }
    if let Ok(std::net::SocketAddr::V4(local)) = socket.local_addr() {
        path.local = Some(*local.ip());
    }
    path.mtu = route_mtu(&socket);
    path.interface = path.local.and_then(interface_with);
    if let Some(name) = &path.interface {
        let read = |what: &str| {
            std::fs::read_to_string(format!("/sys/class/net/{name}/{what}"))
                .ok()
                .and_then(|s| s.trim().parse::<i64>().ok())
                .filter(|v| *v > 0)
                .and_then(|v| u32::try_from(v).ok())
        };
        path.mtu = path.mtu.or_else(|| read("mtu"));
        path.speed_mbps = read("speed");
    }
    path
}

/// The kernel's MTU for a connected socket's route (`IP_MTU`).
fn route_mtu(socket: &UdpSocket) -> Option<u32> {
    use std::os::fd::AsRawFd;
    let mut mtu: libc::c_int = 0;
    let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
    // SAFETY: a valid socket, and an int-sized output buffer whose size is passed.
    let rc = unsafe {
        libc::getsockopt(
            socket.as_raw_fd(),
            libc::IPPROTO_IP,
            libc::IP_MTU,
            (&mut mtu as *mut libc::c_int).cast(),
            &mut len,
        )
    };
    (rc == 0 && mtu > 0).then_some(mtu as u32)
}

/// The name of the interface holding `local`.
fn interface_with(local: Ipv4Addr) -> Option<String> {
    let mut list: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `list`, freed below with freeifaddrs.
    if unsafe { libc::getifaddrs(&mut list) } != 0 {
        return None;
    }
    let mut found = None;
    let mut cur = list;
    while !cur.is_null() {
        // SAFETY: `cur` walks the list getifaddrs returned; each entry and its address
        // stay valid until freeifaddrs.
        let entry = unsafe { &*cur };
        cur = entry.ifa_next;
        if entry.ifa_addr.is_null() || entry.ifa_name.is_null() {
            continue;
        }
        // SAFETY: ifa_addr is non-null and points at a sockaddr of the family it names.
        let family = unsafe { (*entry.ifa_addr).sa_family };
        if i32::from(family) != libc::AF_INET {
            continue;
        }
        // SAFETY: an AF_INET address is a sockaddr_in.
        let sin = unsafe { &*(entry.ifa_addr as *const libc::sockaddr_in) };
        if Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr)) == local {
            // SAFETY: ifa_name is a NUL-terminated string owned by the list.
            let name = unsafe { std::ffi::CStr::from_ptr(entry.ifa_name) };
            found = Some(name.to_string_lossy().into_owned());
            break;
        }
    }
    // SAFETY: `list` came from getifaddrs and is freed once.
    unsafe { libc::freeifaddrs(list) };
    found
}

/// The camera's packet-size constraints (`GevSCPSPacketSize`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketRange {
    /// Smallest size the camera accepts, bytes.
    pub min: u32,
    /// Largest size the camera accepts, bytes.
    pub max: u32,
    /// Step between accepted sizes, bytes (≥ 1).
    pub inc: u32,
}

impl PacketRange {
    /// From the feature's bounds and increment as aravis reports them (unbounded features
    /// report the integer limits).
    pub fn from_feature(bounds: Option<(i64, i64)>, inc: Option<i64>) -> Self {
        let (lo, hi) = bounds.unwrap_or((0, i64::from(u16::MAX)));
        let clamp = |v: i64| v.clamp(GVSP_OVERHEAD as i64 + 4, i64::from(u16::MAX)) as u32;
        let (min, max) = (clamp(lo), clamp(hi));
        Self {
            min: min.min(max),
            max,
            inc: inc.unwrap_or(1).clamp(1, 4096) as u32,
        }
    }
}

/// The largest packet size of `range` that fits in `mtu` and is no larger than `current`:
/// `current` itself when it fits. `None` when even the smallest size does not fit.
pub fn fitting_packet_size(current: u32, mtu: u32, range: PacketRange) -> Option<u32> {
    if current <= mtu {
        return Some(current);
    }
    let limit = mtu.min(range.max);
    if limit < range.min {
        return None;
    }
    // Sizes the camera accepts are min + k·inc.
    Some(range.min + (limit - range.min) / range.inc * range.inc)
}

/// How much a stream asks of its link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamLoad {
    /// Image bytes per frame.
    pub payload_bytes: u64,
    /// Stream packet size (`GevSCPSPacketSize`), bytes.
    pub packet_size: u32,
    /// Inter-packet delay, ns (0: none).
    pub packet_delay_ns: u32,
    /// Link speed, Mb/s.
    pub link_mbps: u32,
}

impl StreamLoad {
    /// Stream packets per frame (data packets, plus the leader and the trailer).
    pub fn packets_per_frame(&self) -> u64 {
        let data = u64::from(self.packet_size.saturating_sub(GVSP_OVERHEAD).max(1));
        self.payload_bytes.div_ceil(data) + 2
    }

    /// The highest frame rate the link carries at this packet size and delay, frames/s.
    pub fn max_frame_rate_hz(&self) -> f64 {
        let wire_bits = f64::from(self.packet_size + ETHERNET_WIRE_OVERHEAD) * 8.0;
        let wire_s = wire_bits / (f64::from(self.link_mbps.max(1)) * 1e6);
        let per_packet_s = wire_s.max(f64::from(self.packet_delay_ns) * 1e-9);
        1.0 / (self.packets_per_frame() as f64 * per_packet_s)
    }
}

/// A warning for the operator when the link cannot carry the configured frame rate with room
/// to spare, or carries it without jumbo frames on a gigabit link (one packet every 12 µs,
/// which costs the host far more than 9000-byte packets do). `None` when all is well or the
/// link speed is unknown.
pub fn link_warning(path: &Path, load: StreamLoad, frame_rate_hz: f64) -> Option<String> {
    let speed = path.speed_mbps?;
    let carried = load.max_frame_rate_hz();
    let interface = path.interface.as_deref().unwrap_or("?");
    let mtu = path
        .mtu
        .map_or_else(|| "unknown".to_string(), |m| m.to_string());
    let rate = format!(
        "at packet size {} the link carries at most {carried:.1} frames/s (configured {frame_rate_hz} Hz)",
        load.packet_size
    );
    if carried < frame_rate_hz {
        return Some(format!(
            "{interface} ({speed} Mb/s, MTU {mtu}) is too slow for the stream: {rate}; \
             frames will be lost. Enable jumbo frames, lower frame_rate_hz or the pixel depth"
        ));
    }
    let jumbo = path.mtu.is_some_and(|m| m >= JUMBO_MTU);
    if !jumbo && speed <= 1000 && frame_rate_hz >= 0.8 * carried {
        return Some(format!(
            "jumbo frames are off on {interface} ({speed} Mb/s, MTU {mtu}): {rate}, and each \
             frame takes {} packets; set the NIC's MTU to 9000 (and the switch's) for full-rate \
             streaming",
            load.packets_per_frame()
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    const RANGE: PacketRange = PacketRange {
        min: 576,
        max: 9000,
        inc: 4,
    };

    #[test]
    fn a_packet_that_fits_is_kept_and_one_that_does_not_is_clamped_to_a_size_the_camera_takes() {
        assert_eq!(fitting_packet_size(1400, 1500, RANGE), Some(1400));
        assert_eq!(fitting_packet_size(9000, 9000, RANGE), Some(9000));
        assert_eq!(fitting_packet_size(9000, 1500, RANGE), Some(1500));
        // 1450 is not 576 + 4k: the largest such size below it.
        assert_eq!(fitting_packet_size(9000, 1450, RANGE), Some(1448));
        // An odd minimum: sizes are min + k·inc.
        let odd = PacketRange {
            min: 577,
            max: 9000,
            inc: 8,
        };
        assert_eq!(fitting_packet_size(9000, 1500, odd), Some(1497));
        // The MTU above the camera's own maximum: its maximum.
        assert_eq!(fitting_packet_size(16000, 65536, RANGE), Some(16000));
        assert_eq!(fitting_packet_size(16000, 12000, RANGE), Some(9000));
        // Nothing fits.
        assert_eq!(fitting_packet_size(9000, 500, RANGE), None);
    }

    #[test]
    fn the_range_of_an_unbounded_feature_is_what_gvsp_can_carry() {
        let r = PacketRange::from_feature(Some((i64::MIN, i64::MAX)), Some(0));
        assert_eq!((r.min, r.max, r.inc), (40, 65535, 1));
        let r = PacketRange::from_feature(Some((576, 9000)), Some(4));
        assert_eq!(r, RANGE);
        let r = PacketRange::from_feature(None, None);
        assert_eq!((r.min, r.max, r.inc), (40, 65535, 1));
    }

    fn full_frame(packet_size: u32, bytes_per_pixel: f64) -> StreamLoad {
        StreamLoad {
            payload_bytes: (2448.0 * 2048.0 * bytes_per_pixel) as u64,
            packet_size,
            packet_delay_ns: 0,
            link_mbps: 1000,
        }
    }

    #[test]
    fn the_frame_rate_a_gigabit_link_carries_follows_from_packets_and_their_wire_cost() {
        // 2448×2048 Mono8 = 5,013,504 bytes: 3,425 packets of 1,464 data bytes at 1500, each
        // 1,538 bytes on the wire (12.304 µs at 1 Gb/s): 23.7 frames/s.
        let l = full_frame(1500, 1.0);
        assert_eq!(l.packets_per_frame(), 3425 + 2);
        let hz = l.max_frame_rate_hz();
        assert!((hz - 1.0 / (3427.0 * 12.304e-6)).abs() < 1e-9, "{hz}");
        assert!((23.6..23.8).contains(&hz), "{hz}");
        // Jumbo frames: 560 packets of 9038 wire bytes: 24.7 frames/s.
        let hz = full_frame(9000, 1.0).max_frame_rate_hz();
        assert!((24.6..24.8).contains(&hz), "{hz}");
        // Mono12p (1.5 bytes a pixel) at 1500: 15.8 frames/s, short of 22.
        let hz = full_frame(1500, 1.5).max_frame_rate_hz();
        assert!((15.7..15.9).contains(&hz), "{hz}");
        // A 50 µs inter-packet delay dominates the 12.3 µs wire time.
        let mut l = full_frame(1500, 1.0);
        l.packet_delay_ns = 50_000;
        let hz = l.max_frame_rate_hz();
        assert!((hz - 1.0 / (3427.0 * 50e-6)).abs() < 1e-9, "{hz}");
    }

    fn gigabit(mtu: u32) -> Path {
        Path {
            interface: Some("eth1".into()),
            local: Some(Ipv4Addr::new(192, 168, 10, 1)),
            mtu: Some(mtu),
            speed_mbps: Some(1000),
        }
    }

    #[test]
    fn the_operator_is_warned_of_a_gigabit_link_without_jumbo_frames_at_full_rate() {
        let w = link_warning(&gigabit(1500), full_frame(1500, 1.0), 22.0).expect("warning");
        assert!(
            w.contains("jumbo frames are off on eth1 (1000 Mb/s, MTU 1500)"),
            "{w}"
        );
        assert!(
            w.contains("at most 23.7 frames/s (configured 22 Hz)"),
            "{w}"
        );
        // Jumbo frames on: quiet.
        assert_eq!(
            link_warning(&gigabit(9000), full_frame(9000, 1.0), 22.0),
            None
        );
        // A low frame rate without jumbo frames: quiet.
        assert_eq!(
            link_warning(&gigabit(1500), full_frame(1500, 1.0), 5.0),
            None
        );
        // More than the link carries, even with jumbo frames.
        let w = link_warning(&gigabit(9000), full_frame(9000, 1.5), 22.0).expect("warning");
        assert!(
            w.contains("too slow") && w.contains("frames will be lost"),
            "{w}"
        );
        // A link of unknown speed (loopback, veth): nothing to say.
        let mut lo = gigabit(65536);
        lo.speed_mbps = None;
        assert_eq!(link_warning(&lo, full_frame(1500, 1.0), 22.0), None);
    }

    #[test]
    fn the_kernel_names_the_loopback_route_and_its_mtu() {
        let p = path_to(Ipv4Addr::LOCALHOST);
        assert_eq!(p.local, Some(Ipv4Addr::LOCALHOST));
        assert_eq!(p.interface.as_deref(), Some("lo"));
        let sys: u32 = std::fs::read_to_string("/sys/class/net/lo/mtu")
            .expect("lo mtu")
            .trim()
            .parse()
            .expect("number");
        // The route's MTU is the interface's, within the largest IPv4 packet.
        assert_eq!(p.mtu, Some(sys.min(65535)));
    }
}
