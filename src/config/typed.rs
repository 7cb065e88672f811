//! Values the file writes as strings (addresses, times, pixel formats, the NMEA talker), parsed
//! into their types while the file is read. A value that does not parse is refused there, with
//! its key and its line.

use crate::formats::nmea::Talker;
use crate::pixel::FormatName;
use chrono::{DateTime, Utc};
use serde::de::Error;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::net::SocketAddr;

/// An IP address and port, naming `key` when it is none.
fn addr(key: &str, text: &str) -> Result<SocketAddr, String> {
    text.parse()
        .map_err(|e| format!("{key} = \"{text}\": not an IP address and port ({e})"))
}

/// An optional address ("" is none).
fn optional_addr<'de, D: Deserializer<'de>>(
    d: D,
    key: &str,
) -> Result<Option<SocketAddr>, D::Error> {
    let text = String::deserialize(d)?;
    if text.is_empty() {
        return Ok(None);
    }
    addr(key, &text).map(Some).map_err(D::Error::custom)
}

/// An address that must be given.
fn required_addr<'de, D: Deserializer<'de>>(d: D, key: &str) -> Result<SocketAddr, D::Error> {
    let text = String::deserialize(d)?;
    addr(key, &text).map_err(D::Error::custom)
}

/// A list of addresses, each named by its index.
fn addr_list<'de, D: Deserializer<'de>>(d: D, key: &str) -> Result<Vec<SocketAddr>, D::Error> {
    let texts = Vec::<String>::deserialize(d)?;
    texts
        .iter()
        .enumerate()
        .map(|(i, text)| {
            let key = format!("{key}[{i}]");
            if text.is_empty() {
                Err(format!("{key}: empty address"))
            } else {
                addr(&key, text)
            }
        })
        .collect::<Result<_, _>>()
        .map_err(D::Error::custom)
}

fn utc_time<'de, D: Deserializer<'de>>(d: D, key: &str) -> Result<DateTime<Utc>, D::Error> {
    let text = String::deserialize(d)?;
    text.parse()
        .map_err(|_| D::Error::custom(format!("{key} = \"{text}\": not an RFC 3339 UTC time")))
}

fn format_name<'de, D: Deserializer<'de>>(d: D, key: &str) -> Result<FormatName, D::Error> {
    let text = String::deserialize(d)?;
    text.parse()
        .map_err(|e| D::Error::custom(format!("{key}: {e}")))
}

fn talker<'de, D: Deserializer<'de>>(d: D, key: &str) -> Result<Talker, D::Error> {
    let text = String::deserialize(d)?;
    text.parse()
        .map_err(|e| D::Error::custom(format!("{key}: {e}")))
}

/// `deserialize_with` functions of the keys, each naming its key.
macro_rules! keyed {
    ($($name:ident: $ty:ty = $parse:ident($key:literal);)*) => {
        $(
            #[doc = concat!("`", $key, "`.")]
            pub(super) fn $name<'de, D: Deserializer<'de>>(d: D) -> Result<$ty, D::Error> {
                $parse(d, $key)
            }
        )*
    };
}

keyed! {
    nmea_udp: Vec<SocketAddr> = addr_list("publish.nmea_udp");
    nmea_tcp: Option<SocketAddr> = optional_addr("publish.nmea_tcp");
    json_tcp: Option<SocketAddr> = optional_addr("publish.json_tcp");
    http: Option<SocketAddr> = optional_addr("publish.http");
    nmea_talker: Talker = talker("publish.nmea_talker");
    foxglove_address: SocketAddr = required_addr("publish.foxglove.address");
    position_udp: Option<SocketAddr> = optional_addr("inputs.position_udp");
    attitude_udp: Option<SocketAddr> = optional_addr("inputs.attitude_udp");
    simulator_time: DateTime<Utc> = utc_time("source.simulator.time");
    camera_pixel_format: FormatName = format_name("source.camera.pixel_format");
}

/// `sensor.pixel_format`, when present.
pub(super) fn sensor_pixel_format<'de, D: Deserializer<'de>>(
    d: D,
) -> Result<Option<FormatName>, D::Error> {
    format_name(d, "sensor.pixel_format").map(Some)
}

/// An optional address as the file writes it ("" for none).
pub(super) fn write_optional_addr<S: Serializer>(
    a: &Option<SocketAddr>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match a {
        Some(a) => s.collect_str(a),
        None => s.serialize_str(""),
    }
}

impl Serialize for FormatName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl Serialize for Talker {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}
