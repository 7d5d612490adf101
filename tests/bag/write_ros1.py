#!/usr/bin/python3
"""ROS 1 bags for hitpr's tests, written with Debian's python3-rosbag and the sensor_msgs /
nav_msgs Python messages, never with hitpr's own code.

  write_ros1.py OUT.bag [none|bz2|lz4]
      the scenario of writers/scenario.mjs (checked point for point by tests/bag/bag_test.cc)
  write_ros1.py OUT.bag --drive DIR
      a drive as an Ouster driver records it: DIR/clouds.txt lists "stamp file.bin" lines (KITTI
      .bin: x y z intensity float32), DIR/poses.tum the odometry (t x y z qx qy qz qw). Each cloud
      becomes an organised 16-row PointCloud2 of 48-byte points on /os_cloud_node/points with a
      NaN point after every 10th return and NaN padding to full rows (is_dense false); each pose
      a nav_msgs/Odometry on /odom.
"""
import math
import struct
import sys

import genpy
import rosbag
from nav_msgs.msg import Odometry
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import PointCloud2, PointField
from tf2_msgs.msg import TFMessage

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


def ouster_cloud(points):
    """points: list of (x, y, z, i); returns (height, width, data)."""
    nan = float("nan")
    rows = []
    for n, p in enumerate(points):
        rows.append(p)
        if (n + 1) % 10 == 0:
            rows.append((nan, nan, nan, 0.0))
    height = 16
    while len(rows) % height:
        rows.append((nan, nan, nan, 0.0))
    width = len(rows) // height
    buf = bytearray(len(rows) * POINT_STEP)
    for n, (x, y, z, i) in enumerate(rows):
        at = n * POINT_STEP
        struct.pack_into("<fff", buf, at, x, y, z)
        struct.pack_into("<fIHHHxxI", buf, at + 16, i, 0, int(min(i, 1.0) * 255), n // width, 0,
                         0 if math.isnan(x) else int(1000 * math.sqrt(x * x + y * y)))
    return height, width, bytes(buf)


def write_drive(out, folder):
    events = []
    with open(folder + "/clouds.txt") as f:
        for line in f:
            stamp, name = line.split()
            events.append((int(round(float(stamp) * 1e9)), "cloud", folder + "/" + name))
    with open(folder + "/poses.tum") as f:
        for line in f:
            v = [float(x) for x in line.split()]
            events.append((int(round(v[0] * 1e9)), "pose", v[1:]))
    events.sort(key=lambda e: e[0])
    with rosbag.Bag(out, "w", compression="lz4") as bag:
        for ns, kind, what in events:
            stamp = genpy.Time(ns // 10**9, ns % 10**9)
            if kind == "cloud":
                with open(what, "rb") as c:
                    raw = c.read()
                pts = [struct.unpack_from("<ffff", raw, 16 * k) for k in range(len(raw) // 16)]
                m = PointCloud2()
                m.header.stamp = stamp
                m.header.frame_id = "os_sensor"
                m.height, m.width, m.data = ouster_cloud(pts)
                m.fields = [PointField(name, off, dt, 1) for name, off, dt in FIELDS]
                m.is_bigendian = False
                m.point_step, m.row_step = POINT_STEP, POINT_STEP * m.width
                m.is_dense = False
                bag.write("/os_cloud_node/points", m, t=stamp)
            else:
                m = Odometry()
                m.header.stamp = stamp
                m.header.frame_id = "odom"
                m.child_frame_id = "base_link"
                p = m.pose.pose
                p.position.x, p.position.y, p.position.z = what[0], what[1], what[2]
                q = p.orientation
                q.x, q.y, q.z, q.w = what[3], what[4], what[5], what[6]
                bag.write("/odom", m, t=stamp)


def main():
    out = sys.argv[1]
    if len(sys.argv) > 3 and sys.argv[2] == "--drive":
        write_drive(out, sys.argv[3])
        return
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
        first = genpy.Time(999930000000 // 10**9, 999930000000 % 10**9)
        static = TransformStamped()
        static.header.stamp = first
        static.header.frame_id = "base_link"
        static.child_frame_id = "os_sensor"
        static.transform.translation.z = 1.5
        static.transform.rotation.w = 1.0
        bag.write("/tf_static", TFMessage([static]), t=first)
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
                tf = TransformStamped()
                tf.header.stamp = stamp
                tf.header.frame_id = "odom"
                tf.child_frame_id = "base_link"
                tf.transform.translation.x = 2 * t
                tf.transform.rotation.z = math.sin(yaw / 2)
                tf.transform.rotation.w = math.cos(yaw / 2)
                bag.write("/tf", TFMessage([tf]), t=stamp)


if __name__ == "__main__":
    main()
