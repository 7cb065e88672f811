#!/usr/bin/env python3
"""Check that a skycompass recording opens in standard robotics tooling.

Usage: check_mcap.py RECORDING.mcap

Validates the file the way `mcap doctor` does, with the `mcap` package: every chunk's CRC and
the data section's CRC (its stream reader, validate_crcs), the summary section's CRC from the
footer, and the summary's statistics and chunk indexes against the records actually there.
Then reads it twice, independently:

1. with the `mcap` package's make_reader (summary and log-time order, chunk CRCs checked
   again), decoding every message on every channel with `mcap_ros2` from the ros2msg schema
   text embedded in the file, and checking the layout the skycompass recording format
   promises (channels, schemas, QoS metadata, stamps, image sizes, quaternion norms, metadata
   paired with every image);
2. with rosbags' AnyReader opened directly on the file, with an empty type store, so that
   every type (the skycompass_msgs ones too) is learned from the definitions embedded in the
   file alone, deserializing every message on every channel; each message must equal what
   mcap_ros2 decoded from the same bytes.

Prints a JSON summary of what was read, for the caller to check against what was recorded:

  {"profile": ..., "counts": {topic: n}, "anyreader_counts": {topic: n},
   "anyreader_types": {topic: type}, "first_image": {...}, "first_imu": {...},
   "images": [{"stamp_ns", "width", "height", "encoding", "step", "crc32"}],
   "imu": [{"stamp_ns", "orientation": [x, y, z, w]}],
   "camera_info": [{"stamp_ns", "width", "height", "distortion_model", "d", "k", "r", "p",
                    "roi": [x_offset, y_offset, height, width]}],
   "metadata": [{"stamp_ns", "pixel_format", "bits", "reverse_x", "reverse_y"}],
   "headings": [{"stamp_ns", "valid", "heading_deg", "heading_std_deg", "error_reason", ...}],
   "schemas": {schema name: schema text}, "schema_text_decoder": "mcap_ros2", "doctor": {...}}

NaN values are written as null. Exits 1 with a message on stderr at the first mismatch, 2 on a
usage error.

Needs: pip install mcap mcap-ros2-support rosbags numpy.
"""

import dataclasses
import json
import math
import sys
import zlib
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

IMAGE_TOPIC = "/camera/image_raw"
METADATA_TOPIC = "/camera/metadata"
CAMERA_INFO_TOPIC = "/camera/camera_info"
IMU_TOPIC = "/ins/imu"
HEADING_TOPIC = "/skycompass/heading"

EXPECTED_CHANNELS = {
    IMAGE_TOPIC: "sensor_msgs/msg/Image",
    METADATA_TOPIC: "skycompass_msgs/msg/FrameMetadata",
    CAMERA_INFO_TOPIC: "sensor_msgs/msg/CameraInfo",
    IMU_TOPIC: "sensor_msgs/msg/Imu",
    HEADING_TOPIC: "skycompass_msgs/msg/HeadingSolution",
}

# The fields of skycompass_msgs/msg/HeadingSolution reported (the header aside).
HEADING_FIELDS = (
    "valid", "heading_deg", "heading_alt_deg", "heading_std_deg", "ambiguity_resolved",
    "ambiguity_margin", "sun_bearing_deg", "sun_bearing_alt_deg", "sun_elevation_deg",
    "sun_elevation_std_deg", "sun_azimuth_deg", "sun_elevation_expected_deg", "turbidity_a",
    "k1", "k2", "residual_rms_deg", "residual_chi2", "similarity", "units_used",
    "units_rejected", "rejected_saturated", "rejected_dark", "rejected_low_dop", "mode",
    "iterations", "error_reason", "error_message",
)
METADATA_FIELDS = (
    "pixel_format", "bits", "exposure_us", "gain_db", "has_device_timestamp",
    "device_timestamp_ns", "camera_serial", "has_frame_counter", "frame_counter",
    "device_temperature_c", "reverse_x", "reverse_y", "sensor_width", "sensor_height",
    "offset_x", "offset_y",
)


class Mismatch(Exception):
    pass


def check(cond, message):
    if not cond:
        raise Mismatch(message)


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def plain(v):
    """A decoded field as JSON: numbers, strings, lists; NaN as None."""
    if isinstance(v, float):
        return None if math.isnan(v) else v
    if isinstance(v, (bool, int, str)):
        return v
    if isinstance(v, np.generic):
        return plain(v.item())
    if isinstance(v, (list, tuple, np.ndarray)):
        return [plain(x) for x in v]
    raise TypeError(f"unexpected field type {type(v).__name__}")


def same(a, b):
    """A message as rosbags decoded it (a dataclass) and as mcap_ros2 did hold equal values,
    field by field (arrays compared as bytes, so NaN equals NaN)."""
    for field in dataclasses.fields(a):
        if field.name.startswith("_"):
            continue
        x, y = getattr(a, field.name), getattr(b, field.name)
        if dataclasses.is_dataclass(x):
            ok = same(x, y)
        elif isinstance(x, np.ndarray):
            if isinstance(y, (bytes, bytearray)):
                y = np.frombuffer(y, dtype=np.uint8)
            ok = x.tobytes() == np.asarray(y, dtype=x.dtype).tobytes()
        elif isinstance(x, list):
            ok = len(x) == len(y) and all(same(u, v) for u, v in zip(x, y))
        elif isinstance(x, float) and math.isnan(x):
            ok = isinstance(y, float) and math.isnan(y)
        else:
            ok = x == y
        if not ok:
            return False
    return True


def doctor(path):
    """Every record in file order with the CRCs checked; the summary against what is there."""
    chunks = 0
    messages = 0
    times = []
    data_end = None
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            inner = [record]
            if isinstance(record, Chunk):
                chunks += 1
                check(record.uncompressed_crc != 0, f"chunk {chunks}: no uncompressed CRC")
                inner = breakup_chunk(record, validate_crc=True)
            for r in inner:
                if isinstance(r, Message):
                    messages += 1
                    times.append(r.log_time)
            if isinstance(record, DataEnd):
                data_end = record
    check(data_end is not None, "no DataEnd record")
    check(data_end.data_section_crc != 0, "the data section has no CRC")
    with open(path, "rb") as f:
        raw = f.read()
    # Footer: opcode 0x02, length 20, summary_start, summary_offset_start, summary_crc; magic.
    footer = raw[-(8 + 1 + 8 + 20) : -8]
    check(footer[0] == 0x02, "the file does not end with a footer")
    summary_start = int.from_bytes(footer[9:17], "little")
    summary_crc = int.from_bytes(footer[25:29], "little")
    check(summary_start != 0, "the footer points at no summary section")
    check(summary_crc != 0, "the footer carries no summary CRC")
    calculated = zlib.crc32(raw[summary_start : len(raw) - 8 - 4])
    check(calculated == summary_crc, f"summary CRC {summary_crc:#x}, calculated {calculated:#x}")
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    check(stats is not None, "the summary has no statistics")
    check(stats.message_count == messages, f"statistics say {stats.message_count} messages, the file holds {messages}")
    check(stats.chunk_count == chunks, f"statistics say {stats.chunk_count} chunks, the file holds {chunks}")
    check(len(summary.chunk_indexes) == chunks, f"{len(summary.chunk_indexes)} chunk indexes for {chunks} chunks")
    if times:
        check(
            (stats.message_start_time, stats.message_end_time) == (min(times), max(times)),
            f"statistics span {stats.message_start_time}..{stats.message_end_time}, messages {min(times)}..{max(times)}",
        )
    check(
        sum(stats.channel_message_counts.values()) == messages,
        "the per-channel counts do not add up to the message count",
    )
    return {"chunks": chunks, "messages": messages}


def run(path):
    doctor_result = doctor(path)
    factory = DecoderFactory()
    decoders = {}
    counts = {}
    decoded = []  # (topic, log_time, message) as mcap_ros2 decoded them, in log-time order
    metadata_by_time = {}
    images = []  # (log_time, msg)
    last_time = None
    schemas = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        check(header.profile == "ros2", f"profile is {header.profile!r}, not 'ros2'")
        summary = reader.get_summary()
        check(summary is not None, "the file has no summary section")
        for channel in summary.channels.values():
            name = EXPECTED_CHANNELS.get(channel.topic)
            check(name is not None, f"unexpected channel {channel.topic}")
            schema = summary.schemas.get(channel.schema_id)
            check(schema is not None, f"{channel.topic}: channel has no schema")
            check(schema.name == name, f"{channel.topic}: schema {schema.name!r}, not {name!r}")
            check(schema.encoding == "ros2msg", f"{channel.topic}: schema encoding {schema.encoding!r}")
            check(channel.message_encoding == "cdr", f"{channel.topic}: message encoding {channel.message_encoding!r}")
            check(
                "offered_qos_profiles" in channel.metadata,
                f"{channel.topic}: no offered_qos_profiles (ros2 profile)",
            )
            schemas[schema.name] = schema.data.decode()

        for schema, channel, message in reader.iter_messages(log_time_order=True):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            t = message.log_time
            check(last_time is None or t >= last_time, f"{topic}: log time {t} out of order")
            last_time = t
            check(message.publish_time == t, f"{topic} at {t}: publish time differs from log time")
            where = f"{topic} at log time {t}"
            msg = decode_with_schema(factory, decoders, schema, message)
            check(stamp_ns(msg.header) == t, f"{where}: header.stamp differs from log time")
            decoded.append((topic, t, msg))
            if topic == IMAGE_TOPIC:
                check(msg.encoding in ("mono8", "mono16"), f"{where}: encoding {msg.encoding!r}")
                bpp = 1 if msg.encoding == "mono8" else 2
                check(msg.step == msg.width * bpp, f"{where}: step {msg.step} != width*{bpp}")
                check(
                    len(msg.data) == msg.step * msg.height,
                    f"{where}: {len(msg.data)} data bytes, expected {msg.step * msg.height}",
                )
                check(msg.is_bigendian == 0, f"{where}: is_bigendian {msg.is_bigendian}")
                check(msg.header.frame_id == "camera", f"{where}: frame_id {msg.header.frame_id!r}")
                images.append((t, msg))
            elif topic == IMU_TOPIC:
                q = [msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w]
                norm = math.sqrt(sum(v * v for v in q))
                check(abs(norm - 1.0) < 1e-9, f"{where}: quaternion norm {norm}")
                check(
                    list(msg.orientation_covariance) == [0.0] * 9,
                    f"{where}: orientation_covariance {list(msg.orientation_covariance)}",
                )
                check(msg.angular_velocity_covariance[0] == -1.0, f"{where}: angular velocity not marked absent")
                check(
                    msg.linear_acceleration_covariance[0] == -1.0,
                    f"{where}: linear acceleration not marked absent",
                )
                check(msg.header.frame_id == "base_link", f"{where}: frame_id {msg.header.frame_id!r}")
            elif topic == METADATA_TOPIC:
                check(msg.bits in (8, 12, 16), f"{where}: bits {msg.bits}")
                metadata_by_time.setdefault(t, []).append(msg)
            elif topic == CAMERA_INFO_TOPIC:
                check(msg.header.frame_id == "camera", f"{where}: frame_id {msg.header.frame_id!r}")
                check(
                    msg.distortion_model in ("equidistant", "plumb_bob"),
                    f"{where}: distortion_model {msg.distortion_model!r}",
                )
                check(len(msg.d) == (4 if msg.distortion_model == "equidistant" else 5), f"{where}: {len(msg.d)} coefficients")
                check(list(msg.p[:3]) == list(msg.k[:3]), f"{where}: P does not start with K")
            elif topic == HEADING_TOPIC:
                check(msg.header.frame_id == "base_link", f"{where}: frame_id {msg.header.frame_id!r}")
                check(msg.valid == (msg.error_reason == ""), f"{where}: valid {msg.valid} with reason {msg.error_reason!r}")
                check(msg.mode in ("cold", "tracking", ""), f"{where}: mode {msg.mode!r}")

    for t, msg in images:
        metas = metadata_by_time.get(t)
        check(metas, f"{IMAGE_TOPIC} at log time {t}: no metadata with the same log time")
        bits = metas[0].bits
        expected = "mono8" if bits == 8 else "mono16"
        check(msg.encoding == expected, f"{IMAGE_TOPIC} at {t}: bits {bits} but encoding {msg.encoding}")
        if bits == 12:
            values = np.frombuffer(bytes(msg.data), dtype="<u2")
            check(int(values.max(initial=0)) <= 4095, f"{IMAGE_TOPIC} at {t}: 12-bit data above 4095")
    check(counts.get(IMAGE_TOPIC, 0) == counts.get(METADATA_TOPIC, 0), "image and metadata counts differ")
    if summary.statistics is not None:
        by_topic = {}
        for channel_id, n in summary.statistics.channel_message_counts.items():
            topic = summary.channels[channel_id].topic
            by_topic[topic] = by_topic.get(topic, 0) + n
        check(by_topic == counts, f"summary counts {by_topic} differ from messages read {counts}")

    any_counts, any_types = anyreader(path, decoded)
    check(any_counts == counts, f"rosbags AnyReader read {any_counts}, the mcap reader {counts}")

    def report(topic, fields):
        return [
            {"stamp_ns": t, **{k: plain(getattr(m, k)) for k in fields}}
            for tp, t, m in decoded
            if tp == topic
        ]

    first_image = images[0][1] if images else None
    return {
        "profile": header.profile,
        "counts": counts,
        "anyreader_counts": any_counts,
        "anyreader_types": any_types,
        "first_image": first_image
        and {
            "width": int(first_image.width),
            "height": int(first_image.height),
            "encoding": first_image.encoding,
            "step": int(first_image.step),
            "is_bigendian": int(first_image.is_bigendian),
            "frame_id": first_image.header.frame_id,
            "first_8_bytes": [int(b) for b in bytes(first_image.data[:8])],
        },
        "first_imu": next(
            (
                {"orientation": [m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w],
                 "frame_id": m.header.frame_id}
                for tp, _, m in decoded
                if tp == IMU_TOPIC
            ),
            None,
        ),
        "images": [
            {"stamp_ns": t, "width": int(m.width), "height": int(m.height), "encoding": m.encoding,
             "step": int(m.step), "crc32": zlib.crc32(bytes(m.data))}
            for t, m in images
        ],
        "imu": [
            {"stamp_ns": t, "orientation": [m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w]}
            for tp, t, m in decoded
            if tp == IMU_TOPIC
        ],
        "camera_info": [
            {"stamp_ns": t, "width": int(m.width), "height": int(m.height),
             "distortion_model": m.distortion_model, "d": plain(m.d), "k": plain(m.k),
             "r": plain(m.r), "p": plain(m.p),
             "roi": [int(m.roi.x_offset), int(m.roi.y_offset), int(m.roi.height), int(m.roi.width)]}
            for tp, t, m in decoded
            if tp == CAMERA_INFO_TOPIC
        ],
        "metadata": report(METADATA_TOPIC, METADATA_FIELDS),
        "headings": report(HEADING_TOPIC, HEADING_FIELDS),
        "schemas": schemas,
        "schema_text_decoder": "mcap_ros2",
        "doctor": doctor_result,
    }


def anyreader(path, decoded):
    """Reads the file with rosbags' AnyReader alone, every type from the file's definitions;
    every message must equal the one mcap_ros2 decoded."""
    counts = {}
    types = {}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        for conn in reader.connections:
            types[conn.topic] = conn.msgtype
        i = 0
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            check(i < len(decoded), f"rosbags reads more messages than the mcap reader ({conn.topic} at {t})")
            topic, log_time, other = decoded[i]
            check((topic, log_time) == (conn.topic, t), f"rosbags reads {conn.topic} at {t} where mcap has {topic} at {log_time}")
            check(same(msg, other), f"{topic} at {t}: rosbags and mcap_ros2 decode different values")
            i += 1
    return counts, types


def decode_with_schema(factory, decoders, schema, message):
    key = schema.id
    if key not in decoders:
        decoders[key] = factory.decoder_for("cdr", schema)
    check(decoders[key] is not None, f"schema {schema.name}: no decoder from its text")
    return decoders[key](message.data)


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    try:
        result = run(argv[1])
    except Mismatch as e:
        print(f"interop_check: {argv[1]}: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - any failure to read is a mismatch
        print(f"interop_check: {argv[1]}: cannot read: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
