// The recording every test bag carries, written by independent writers (this folder: MCAP and
// .db3; ../write_ros1.py: ROS 1) and checked point for point by tests/bag/bag_test.cc, which
// computes the same values from the same formulas.
//
// Clouds: topic /os_cloud_node/points, frame os_sensor, NUM_CLOUDS clouds stamped
// 1000 s + 0.1 s * i; the Ouster driver's 48-byte point (x y z float32 at 0/4/8, intensity
// float32 at 16, t uint32 at 20, reflectivity uint16 at 24, ring uint16 at 26, ambient uint16
// at 28, range uint32 at 32), organised HEIGHT x WIDTH, is_dense false. Point (r, k) of cloud
// i: NaN where (i + r * WIDTH + k) % 5 == 3, else x = i + 0.5 k, y = -0.25 r,
// z = 0.125 (k + r), intensity = 10 k + r + i.
// Odometry: topic /odom, frame odom, child base_link, stamped 999.93 s + 0.05 s * j for
// j = 0 .. 2 NUM_CLOUDS + 1: x = 2 (t - 1000), y = z = 0, yaw = 0.1 (t - 1000) rad.
// The same motion on /tf (odom -> base_link at the odometry's stamps), and on /tf_static
// base_link -> os_sensor, 1.5 m up (SENSOR_Z).
export const NUM_CLOUDS = 12;
export const HEIGHT = 4;
export const WIDTH = 8;
export const POINT_STEP = 48;

export function cloudStamp(i) {
  return { sec: 1000 + Math.floor(i / 10), nsec: (i % 10) * 100000000 };
}

export function cloudData(i) {
  const buf = Buffer.alloc(HEIGHT * WIDTH * POINT_STEP);
  for (let r = 0; r < HEIGHT; ++r) {
    for (let k = 0; k < WIDTH; ++k) {
      const at = (r * WIDTH + k) * POINT_STEP;
      const missing = (i + r * WIDTH + k) % 5 === 3;
      buf.writeFloatLE(missing ? NaN : i + 0.5 * k, at);
      buf.writeFloatLE(missing ? NaN : -0.25 * r, at + 4);
      buf.writeFloatLE(missing ? NaN : 0.125 * (k + r), at + 8);
      buf.writeFloatLE(10 * k + r + i, at + 16);
      buf.writeUInt32LE(1000 * k, at + 20);
      buf.writeUInt16LE(7 * k, at + 24);
      buf.writeUInt16LE(r, at + 26);
      buf.writeUInt16LE(3, at + 28);
      buf.writeUInt32LE(5000 + k, at + 32);
    }
  }
  return buf;
}

export const FIELDS = [
  ["x", 0, 7], ["y", 4, 7], ["z", 8, 7], ["intensity", 16, 7], ["t", 20, 6],
  ["reflectivity", 24, 4], ["ring", 26, 4], ["ambient", 28, 4], ["range", 32, 6],
];

export const NUM_POSES = 2 * NUM_CLOUDS + 2;
export const SENSOR_Z = 1.5;
// Stamp of pose j in nanoseconds (BigInt) and its pose.
export function poseStampNs(j) {
  return 999930000000n + BigInt(j) * 50000000n;
}
export function pose(j) {
  const t = Number(poseStampNs(j) - 1000000000000n) / 1e9;
  const yaw = 0.1 * t;
  return { x: 2 * t, y: 0, z: 0, qx: 0, qy: 0, qz: Math.sin(yaw / 2), qw: Math.cos(yaw / 2) };
}
export function splitNs(ns) {
  return { sec: Number(ns / 1000000000n), nsec: Number(ns % 1000000000n) };
}
export function cloudStampNs(i) {
  const s = cloudStamp(i);
  return BigInt(s.sec) * 1000000000n + BigInt(s.nsec);
}
