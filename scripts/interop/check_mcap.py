#!/usr/bin/env python3
"""Check that a skycompass recording opens in standard robotics tooling.

Usage: check_mcap.py RECORDING.mcap

Validates the file the way `mcap doctor` does, with the `mcap` package: every chunk's CRC and
the data section's CRC (its stream reader, validate_crcs), the summary section's CRC from the
footer, and the summary's statistics and chunk indexes against the records actually there.
Then reads it with make_reader (summary and log-time order, chunk CRCs checked again), decodes
every /camera/image_raw and /ins/imu message with rosbags' ROS 2 Humble type store, and, when
the `mcap-ros2-support` package is installed, decodes them again from the schema text embedded
in the file (which checks that the ros2msg definitions parse). Checks the layout the skycompass
recording format promises and prints a JSON summary:

  {"profile": ..., "counts": {topic: n}, "first_image": {"width", "height", "encoding",
   "step", "is_bigendian", "frame_id", "first_8_bytes"}, "first_imu": {"orientation": [x, y, z, w],
   "frame_id"}, "schema_text_decoder": "mcap_ros2" | "unavailable"}

Exits 1 with a message on stderr at the first mismatch, 2 on a usage error.

Needs: pip install mcap rosbags numpy (optionally mcap-ros2-support).
"""

import json
import math
import sys
import zlib

import numpy as np
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.typesys import Stores, get_typestore

IMAGE_TOPIC = "/camera/image_raw"
METADATA_TOPIC = "/camera/metadata"
IMU_TOPIC = "/ins/imu"
HEADING_TOPIC = "/skycompass/heading"

EXPECTED_CHANNELS = {
    IMAGE_TOPIC: ("sensor_msgs/msg/Image", "ros2msg", "cdr"),
    METADATA_TOPIC: (None, "jsonschema", "json"),
    IMU_TOPIC: ("sensor_msgs/msg/Imu", "ros2msg", "cdr"),
    HEADING_TOPIC: (None, "jsonschema", "json"),
}


class Mismatch(Exception):
    pass


def check(cond, message):
    if not cond:
        raise Mismatch(message)


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def schema_text_decoder():
    try:
        from mcap_ros2.decoder import DecoderFactory
    except ImportError:
        return None
    return DecoderFactory()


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
    store = get_typestore(Stores.ROS2_HUMBLE)
    factory = schema_text_decoder()
    decoders = {}
    counts = {}
    first_image = None
    first_imu = None
    metadata_by_time = {}
    images = []  # (log_time, msg)
    last_time = None
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        check(header.profile == "ros2", f"profile is {header.profile!r}, not 'ros2'")
        summary = reader.get_summary()
        check(summary is not None, "the file has no summary section")
        for channel in summary.channels.values():
            expected = EXPECTED_CHANNELS.get(channel.topic)
            if expected is None:
                continue
            schema = summary.schemas.get(channel.schema_id)
            check(schema is not None, f"{channel.topic}: channel has no schema")
            name, schema_encoding, message_encoding = expected
            if name is not None:
                check(schema.name == name, f"{channel.topic}: schema {schema.name!r}, not {name!r}")
            check(
                schema.encoding == schema_encoding,
                f"{channel.topic}: schema encoding {schema.encoding!r}, not {schema_encoding!r}",
            )
            check(
                channel.message_encoding == message_encoding,
                f"{channel.topic}: message encoding {channel.message_encoding!r}",
            )
            if message_encoding == "cdr":
                check(
                    "offered_qos_profiles" in channel.metadata,
                    f"{channel.topic}: no offered_qos_profiles (ros2 profile)",
                )
            if schema_encoding == "jsonschema":
                json.loads(schema.data)

        for schema, channel, message in reader.iter_messages(log_time_order=True):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            t = message.log_time
            check(last_time is None or t >= last_time, f"{topic}: log time {t} out of order")
            last_time = t
            check(message.publish_time == t, f"{topic} at {t}: publish time differs from log time")
            where = f"{topic} at log time {t}"
            if topic == IMAGE_TOPIC:
                msg = store.deserialize_cdr(message.data, "sensor_msgs/msg/Image")
                check(msg.encoding in ("mono8", "mono16"), f"{where}: encoding {msg.encoding!r}")
                bpp = 1 if msg.encoding == "mono8" else 2
                check(msg.step == msg.width * bpp, f"{where}: step {msg.step} != width*{bpp}")
                check(
                    len(msg.data) == msg.step * msg.height,
                    f"{where}: {len(msg.data)} data bytes, expected {msg.step * msg.height}",
                )
                check(msg.is_bigendian == 0, f"{where}: is_bigendian {msg.is_bigendian}")
                check(msg.header.frame_id == "camera", f"{where}: frame_id {msg.header.frame_id!r}")
                check(stamp_ns(msg.header) == t, f"{where}: header.stamp differs from log time")
                if factory is not None:
                    other = decode_with_schema(factory, decoders, schema, message)
                    check(
                        (other.width, other.height, other.encoding, other.step)
                        == (msg.width, msg.height, msg.encoding, msg.step)
                        and bytes(other.data) == bytes(msg.data),
                        f"{where}: schema-text decoder disagrees with rosbags",
                    )
                images.append((t, msg))
                if first_image is None:
                    first_image = {
                        "width": int(msg.width),
                        "height": int(msg.height),
                        "encoding": msg.encoding,
                        "step": int(msg.step),
                        "is_bigendian": int(msg.is_bigendian),
                        "frame_id": msg.header.frame_id,
                        "first_8_bytes": [int(b) for b in bytes(msg.data[:8])],
                    }
            elif topic == IMU_TOPIC:
                msg = store.deserialize_cdr(message.data, "sensor_msgs/msg/Imu")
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
                check(stamp_ns(msg.header) == t, f"{where}: header.stamp differs from log time")
                if factory is not None:
                    other = decode_with_schema(factory, decoders, schema, message)
                    q2 = [other.orientation.x, other.orientation.y, other.orientation.z, other.orientation.w]
                    check(q2 == q, f"{where}: schema-text decoder disagrees with rosbags")
                if first_imu is None:
                    first_imu = {"orientation": q, "frame_id": msg.header.frame_id}
            elif topic == METADATA_TOPIC:
                meta = json.loads(message.data)
                for key in ("pixel_format", "bits", "reverse_x", "reverse_y"):
                    check(key in meta, f"{where}: metadata lacks {key!r}")
                metadata_by_time.setdefault(t, []).append(meta)
            elif topic == HEADING_TOPIC:
                json.loads(message.data)

    for t, msg in images:
        metas = metadata_by_time.get(t)
        check(metas, f"{IMAGE_TOPIC} at log time {t}: no metadata with the same log time")
        bits = metas[0]["bits"]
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

    return {
        "profile": header.profile,
        "counts": counts,
        "first_image": first_image,
        "first_imu": first_imu,
        "schema_text_decoder": "mcap_ros2" if factory is not None else "unavailable",
        "doctor": doctor_result,
    }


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
