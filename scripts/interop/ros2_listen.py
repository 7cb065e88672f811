"""Subscribes to the daemon's ROS 2 topics (and `ros_discovery_info`, where ROS 2 nodes
announce themselves) with Eclipse Cyclone DDS (the `cyclonedds` PyPI
package, an independent DDS implementation), the ROS 2 IDL types declared here as rmw
declares them on the wire (`sensor_msgs::msg::dds_::Imu_` on `rt/<topic>`), and prints one
JSON line per sample received.

    ros2_listen.py DOMAIN IMU_TOPIC DIAGNOSTICS_TOPIC SECONDS STAMPS [best_effort|reliable]

The last argument is the Imu reader's reliability (default best_effort, which matches either
kind of writer; a reliable reader matches only a reliable writer).

Stops when STAMPS distinct Imu stamps, a diagnostics array and a node announcement have
arrived, or after SECONDS. Prints {"ready": true} on standard error once the readers exist.
"""

import json
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    header: Header
    orientation: Quaternion
    orientation_covariance: array[float64, 9]
    angular_velocity: Vector3
    angular_velocity_covariance: array[float64, 9]
    linear_acceleration: Vector3
    linear_acceleration_covariance: array[float64, 9]


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: array[uint8, 16]


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str
    node_name: str
    reader_gid_seq: sequence[Gid]
    writer_gid_seq: sequence[Gid]


@dataclass
class ParticipantEntitiesInfo(
    IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"
):
    gid: Gid
    node_entities_info_seq: sequence[NodeEntitiesInfo]


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def main():
    domain, imu_topic, diag_topic = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    seconds, stamps = float(sys.argv[4]), int(sys.argv[5])
    reliable = len(sys.argv) > 6 and sys.argv[6] == "reliable"
    dp = DomainParticipant(domain)
    # The diagnostics reader is reliable, as ROS 2's default profile is.
    imu_reader = DataReader(
        dp,
        Topic(dp, "rt" + imu_topic, Imu),
        qos=Qos(
            Policy.Reliability.Reliable(max_blocking_time=0)
            if reliable
            else Policy.Reliability.BestEffort,
            Policy.History.KeepLast(100),
        ),
    )
    diag_reader = DataReader(
        dp,
        Topic(dp, "rt" + diag_topic, DiagnosticArray),
        qos=Qos(
            Policy.Reliability.Reliable(max_blocking_time=0),
            Policy.History.KeepLast(100),
        ),
    )
    nodes_reader = DataReader(
        dp,
        Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo),
        qos=Qos(
            Policy.Reliability.Reliable(max_blocking_time=0),
            Policy.Durability.TransientLocal,
            Policy.History.KeepLast(10),
        ),
    )
    print(json.dumps({"ready": True}), file=sys.stderr, flush=True)
    seen, diagnostics, announcements = set(), 0, 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and (
        len(seen) < stamps or diagnostics == 0 or announcements == 0
    ):
        for m in imu_reader.take(N=100):
            seen.add(stamp_ns(m.header))
            q = m.orientation
            print(json.dumps({
                "topic": "imu",
                "stamp_ns": stamp_ns(m.header),
                "frame_id": m.header.frame_id,
                "q": [q.x, q.y, q.z, q.w],
                "orientation_covariance": list(m.orientation_covariance),
                "angular_velocity_covariance": list(m.angular_velocity_covariance),
                "linear_acceleration_covariance": list(m.linear_acceleration_covariance),
            }), flush=True)
        for m in diag_reader.take(N=100):
            diagnostics += 1
            for s in m.status:
                print(json.dumps({
                    "topic": "diagnostics",
                    "stamp_ns": stamp_ns(m.header),
                    "frame_id": m.header.frame_id,
                    "level": int(s.level),
                    "name": s.name,
                    "message": s.message,
                    "hardware_id": s.hardware_id,
                    "values": {kv.key: kv.value for kv in s.values},
                }), flush=True)
        for m in nodes_reader.take(N=10):
            announcements += 1
            print(json.dumps({
                "topic": "ros_discovery_info",
                "nodes": [
                    {
                        "namespace": n.node_namespace,
                        "name": n.node_name,
                        "writers": len(n.writer_gid_seq),
                    }
                    for n in m.node_entities_info_seq
                ],
            }), flush=True)
        time.sleep(0.01)


if __name__ == "__main__":
    main()
