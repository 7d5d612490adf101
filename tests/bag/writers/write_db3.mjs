// Writes the scenario (scenario.mjs) as rosbag2 SQLite storage: the CDR bytes from
// @foxglove/cdr's CdrWriter, field by field, printed as SQL for the sqlite3 shell:
//   node write_db3.mjs | sqlite3 OUT.db3
import { CdrWriter } from "@foxglove/cdr";
import * as S from "./scenario.mjs";

const lines = [];
lines.push("BEGIN;");
lines.push("CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);");
lines.push("INSERT INTO schema VALUES (3, 'humble');");
lines.push("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, " +
  "serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);");
lines.push("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, " +
  "timestamp INTEGER NOT NULL, data BLOB NOT NULL);");
lines.push("CREATE INDEX timestamp_idx ON messages (timestamp ASC);");
lines.push("INSERT INTO topics VALUES (1, '/os_cloud_node/points', 'sensor_msgs/msg/PointCloud2', 'cdr', '');");
lines.push("INSERT INTO topics VALUES (2, '/odom', 'nav_msgs/msg/Odometry', 'cdr', '');");
lines.push("INSERT INTO topics VALUES (3, '/tf', 'tf2_msgs/msg/TFMessage', 'cdr', '');");
lines.push("INSERT INTO topics VALUES (4, '/tf_static', 'tf2_msgs/msg/TFMessage', 'cdr', '');");

// tf2_msgs/TFMessage with one transform.
function tf(sec, nsec, parent, child, t, q) {
  const w = new CdrWriter();
  w.sequenceLength(1);
  header(w, sec, nsec, parent);
  w.string(child);
  for (const v of [...t, ...q]) w.float64(v);
  return Buffer.from(w.data).toString("hex");
}

function header(w, sec, nsec, frame) {
  w.int32(sec);
  w.uint32(nsec);
  w.string(frame);
}

let id = 1;
for (let i = 0; i < S.NUM_CLOUDS; ++i) {
  const w = new CdrWriter();
  const s = S.cloudStamp(i);
  header(w, s.sec, s.nsec, "os_sensor");
  w.uint32(S.HEIGHT);
  w.uint32(S.WIDTH);
  w.sequenceLength(S.FIELDS.length);
  for (const [name, offset, datatype] of S.FIELDS) {
    w.string(name);
    w.uint32(offset);
    w.uint8(datatype);
    w.uint32(1);
  }
  w.uint8(0);  // is_bigendian
  w.uint32(S.POINT_STEP);
  w.uint32(S.POINT_STEP * S.WIDTH);
  w.uint8Array(new Uint8Array(S.cloudData(i)), true);
  w.uint8(0);  // is_dense
  lines.push(`INSERT INTO messages VALUES (${id++}, 1, ${S.cloudStampNs(i)}, X'${Buffer.from(w.data).toString("hex")}');`);
}
for (let j = 0; j < S.NUM_POSES; ++j) {
  const w = new CdrWriter();
  const s = S.splitNs(S.poseStampNs(j));
  const p = S.pose(j);
  header(w, s.sec, s.nsec, "odom");
  w.string("base_link");
  for (const v of [p.x, p.y, p.z, p.qx, p.qy, p.qz, p.qw]) w.float64(v);
  for (let k = 0; k < 36; ++k) w.float64(0);
  for (const v of [2, 0, 0, 0, 0, 0.1]) w.float64(v);
  for (let k = 0; k < 36; ++k) w.float64(0);
  lines.push(`INSERT INTO messages VALUES (${id++}, 2, ${S.poseStampNs(j)}, X'${Buffer.from(w.data).toString("hex")}');`);
  lines.push(`INSERT INTO messages VALUES (${id++}, 3, ${S.poseStampNs(j)}, X'${tf(s.sec, s.nsec, "odom", "base_link", [p.x, p.y, p.z], [p.qx, p.qy, p.qz, p.qw])}');`);
}
{
  const s = S.splitNs(S.poseStampNs(0));
  lines.push(`INSERT INTO messages VALUES (${id++}, 4, ${S.poseStampNs(0)}, X'${tf(s.sec, s.nsec, "base_link", "os_sensor", [0, 0, S.SENSOR_Z], [0, 0, 0, 1])}');`);
}
lines.push("COMMIT;");
process.stdout.write(lines.join("\n") + "\n");
