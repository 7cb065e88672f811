#!/usr/bin/env python3
"""Rewrite a skycompass recording with rosbags, changing only times and message order.

Usage: rewrite_recording.py BASE.mcap OUT_DIR CASE H0 RATE PITCH ROLL

Reads the raw images of BASE.mcap (a recording skycompass wrote, read with the `mcap` package
and decoded with rosbags' ROS 2 Humble type store) and writes them again, with an attitude
reference at 100 Hz on /ins/imu, as a rosbag2 directory OUT_DIR with MCAP storage (rosbags'
own writer). The vehicle turns at a constant RATE (degrees per second) from heading H0 at the
first frame's stamp, at constant PITCH and ROLL (degrees), so the attitude at any time is
known; the IMU samples fall 3 ms after every 10 ms tick, never at a frame's time, except in
the case `interleaved`. Image stamps are kept. CASE:

  ordered         IMU and images logged at their stamps.
  imu_before      IMU samples logged 0.5 s before their stamps.
  imu_after       IMU samples logged 0.3 s after their stamps.
  interleaved     IMU samples at the frame stamps too, each written after its image at the
                  same log time.
  image_late      Images logged 50 ms after their stamps.
  no_orientation  One sample next to the sixth frame has no orientation
                  (orientation_covariance[0] = -1).
  relogged        Every message logged an hour after its stamp (a bag re-recorded later).
  short_imu       The IMU stops 0.25 s before the last frame: the last frames have no sample
                  after them.

Prints the path of the written .mcap file. Exits 2 on a usage error.

Needs: pip install mcap rosbags numpy.
"""

import math
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

CASES = (
    "ordered",
    "imu_before",
    "imu_after",
    "interleaved",
    "image_late",
    "no_orientation",
    "relogged",
    "short_imu",
)
IMAGE = "/camera/image_raw"
IMU = "/ins/imu"


def quaternion(heading, pitch, roll):
    """ENU orientation [x, y, z, w] of a forward-left-up body (REP 103), from the rotation
    matrix Rz(90 - heading) Ry(-pitch) Rx(roll) built column by column."""
    yaw, p, r = math.radians(90.0 - heading), math.radians(-pitch), math.radians(roll)
    cz, sz = math.cos(yaw), math.sin(yaw)
    cy, sy = math.cos(p), math.sin(p)
    cx, sx = math.cos(r), math.sin(r)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    m = rz @ ry @ rx
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    if w > 1e-6:
        x = (m[2, 1] - m[1, 2]) / (4 * w)
        y = (m[0, 2] - m[2, 0]) / (4 * w)
        z = (m[1, 0] - m[0, 1]) / (4 * w)
    else:
        raise ValueError("attitude too close to a half turn for this test")
    return [x, y, z, w]


def main(argv):
    if len(argv) != 8 or argv[3] not in CASES:
        print(__doc__, file=sys.stderr)
        return 2
    base, out, case = Path(argv[1]), Path(argv[2]), argv[3]
    h0, rate, pitch, roll = (float(v) for v in argv[4:8])
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image = ts.types["sensor_msgs/msg/Image"]
    Imu = ts.types["sensor_msgs/msg/Imu"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Quaternion = ts.types["geometry_msgs/msg/Quaternion"]
    Vector3 = ts.types["geometry_msgs/msg/Vector3"]

    images = []
    with open(base, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[IMAGE]):
            img = ts.deserialize_cdr(message.data, "sensor_msgs/msg/Image")
            stamp = img.header.stamp.sec * 10**9 + img.header.stamp.nanosec
            images.append((stamp, img))
    if not images:
        print(f"{base}: no images", file=sys.stderr)
        return 1
    images.sort(key=lambda x: x[0])
    t0 = images[0][0]

    def imu_msg(t_ns, with_orientation=True):
        h = h0 + rate * (t_ns - t0) * 1e-9
        q = quaternion(h, pitch, roll)
        cov = np.zeros(9)
        if not with_orientation:
            cov[0] = -1.0
        none = np.zeros(9)
        none[0] = -1.0
        return Imu(
            header=Header(
                stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="base_link"
            ),
            orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            orientation_covariance=cov,
            angular_velocity=Vector3(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=none.copy(),
            linear_acceleration=Vector3(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=none.copy(),
        )

    # 100 Hz from 50 ms before the first frame to 50 ms after the last, 3 ms after each tick.
    start, end = t0 - 50_000_000, images[-1][0] + 50_000_000
    imu_times = list(range(start + 3_000_000, end, 10_000_000))
    frame_times = [t for t, _ in images]
    if case == "short_imu":
        imu_times = [t for t in imu_times if t < frame_times[-1] - 250_000_000]
    if case == "interleaved":
        imu_times = sorted(set(imu_times) | set(frame_times))
    dropped = None
    if case == "no_orientation":
        sixth = frame_times[5]
        dropped = min(imu_times, key=lambda t: abs(t - sixth))

    # (log time, order, topic, message): the order breaks ties as the case asks.
    records = []
    for t in imu_times:
        log = t
        if case == "imu_before":
            log = t - 500_000_000
        elif case == "imu_after":
            log = t + 300_000_000
        elif case == "relogged":
            log = t + 3600 * 10**9
        records.append((log, 1, IMU, imu_msg(t, t != dropped)))
    for t, img in images:
        log = t
        if case == "image_late":
            log = t + 50_000_000
        elif case == "relogged":
            log = t + 3600 * 10**9
        records.append((log, 0, IMAGE, img))
    records.sort(key=lambda r: (r[0], r[1]))

    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {
            IMAGE: writer.add_connection(IMAGE, Image.__msgtype__, typestore=ts),
            IMU: writer.add_connection(IMU, Imu.__msgtype__, typestore=ts),
        }
        for log, _, topic, msg in records:
            writer.write(conns[topic], log, ts.serialize_cdr(msg, msg.__msgtype__))
    files = sorted(out.glob("*.mcap"))
    if len(files) != 1:
        print(f"{out}: expected one .mcap file, found {files}", file=sys.stderr)
        return 1
    print(files[0])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
