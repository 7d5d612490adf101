#!/usr/bin/python3
"""Writes the scenario of writers/scenario.mjs as a ROS 1 bag with Debian's python3-rosbag and
the sensor_msgs / nav_msgs Python messages: /usr/bin/python3 write_ros1.py OUT.bag [none|bz2|lz4]"""
import math
import struct
import sys

import genpy
import rosbag
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2, PointField

NUM_CLOUDS, HEIGHT, WIDTH, POINT_STEP = 12, 4, 8, 48
FIELDS = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6),
          ("reflectivity", 24, 4), ("ring", 26, 4), ("ambient", 28, 4), ("range", 32, 6)]
NUM_POSES = 2 * NUM_CLOUDS + 2


def cloud_data(i):
    buf = bytearray(HEIGHT * WIDTH * POINT_STEP)
    nan = float("nan")
    for r in range(HEIGHT):
        for k in range(WIDTH):
            at = (r * WIDTH + k) * POINT_STEP
            missing = (i + r * WIDTH + k) % 5 == 3
            struct.pack_into("<fff", buf, at, nan if missing else i + 0.5 * k,
                             nan if missing else -0.25 * r, nan if missing else 0.125 * (k + r))
            struct.pack_into("<fIHHHxxI", buf, at + 16, 10 * k + r + i, 1000 * k, 7 * k, r, 3,
                             5000 + k)
    return bytes(buf)


def main():
    out = sys.argv[1]
    compression = sys.argv[2] if len(sys.argv) > 2 else "lz4"
    events = []
    for i in range(NUM_CLOUDS):
        ns = 1000 * 10**9 + i * 10**8
        events.append((ns, "cloud", i))
    for j in range(NUM_POSES):
        ns = 999930000000 + j * 50000000
        events.append((ns, "pose", j))
    events.sort()
    with rosbag.Bag(out, "w", compression=compression, chunk_threshold=4096) as bag:
        for ns, kind, n in events:
            stamp = genpy.Time(ns // 10**9, ns % 10**9)
            if kind == "cloud":
                m = PointCloud2()
                m.header.stamp = stamp
                m.header.frame_id = "os_sensor"
                m.height, m.width = HEIGHT, WIDTH
                m.fields = [PointField(name, off, dt, 1) for name, off, dt in FIELDS]
                m.is_bigendian = False
                m.point_step, m.row_step = POINT_STEP, POINT_STEP * WIDTH
                m.data = cloud_data(n)
                m.is_dense = False
                bag.write("/os_cloud_node/points", m, t=stamp)
            else:
                t = (ns - 1000 * 10**9) / 1e9
                yaw = 0.1 * t
                m = Odometry()
                m.header.stamp = stamp
                m.header.frame_id = "odom"
                m.child_frame_id = "base_link"
                m.pose.pose.position.x = 2 * t
                m.pose.pose.orientation.z = math.sin(yaw / 2)
                m.pose.pose.orientation.w = math.cos(yaw / 2)
                bag.write("/odom", m, t=stamp)


if __name__ == "__main__":
    main()
