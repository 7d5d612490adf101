// Writes the scenario (scenario.mjs) as a ROS 2 MCAP bag with @mcap/core and
// @foxglove/rosmsg2-serialization: node write_mcap.mjs OUT.mcap none|lz4|zstd
import { McapWriter } from "@mcap/core";
import { MessageWriter } from "@foxglove/rosmsg2-serialization";
import { parse } from "@foxglove/rosmsg";
import zstd from "@foxglove/wasm-zstd";
import lz4 from "lz4js";
import { open } from "node:fs/promises";
import * as S from "./scenario.mjs";

const [out, compression = "zstd"] = process.argv.slice(2);

// The dependency definitions a schema's text carries after its own fields.
const VECTOR3 = `
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z`;
const QUATERNION = `
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w`;
const HEADER = `
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec`;
const CLOUD_DEF = `std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8=1
uint8 UINT8=2
uint8 INT16=3
uint8 UINT16=4
uint8 INT32=5
uint8 UINT32=6
uint8 FLOAT32=7
uint8 FLOAT64=8
string name
uint32 offset
uint8 datatype
uint32 count${HEADER}`;
const ODOM_DEF = `std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
================================================================================
MSG: geometry_msgs/PoseWithCovariance
geometry_msgs/Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z${QUATERNION}
================================================================================
MSG: geometry_msgs/TwistWithCovariance
geometry_msgs/Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular${VECTOR3}${HEADER}`;

const TF_DEF = `geometry_msgs/TransformStamped[] transforms
================================================================================
MSG: geometry_msgs/TransformStamped
std_msgs/Header header
string child_frame_id
geometry_msgs/Transform transform
================================================================================
MSG: geometry_msgs/Transform
geometry_msgs/Vector3 translation
geometry_msgs/Quaternion rotation${VECTOR3}${QUATERNION}${HEADER}`;

await zstd.isLoaded;
const handle = await open(out, "w");
let position = 0n;
const writable = {
  position: () => position,
  write: async (buffer) => {
    await handle.write(buffer);
    position += BigInt(buffer.byteLength);
  },
};
const compressChunk =
  compression === "none" ? undefined
  : (data) => compression === "lz4"
    ? { compression: "lz4", compressedData: lz4.compress(data) }
    : { compression: "zstd", compressedData: zstd.compress(data, 3) };
const writer = new McapWriter({ writable, chunkSize: 4096, compressChunk,
  useChunks: true });
await writer.start({ profile: "ros2", library: "hitpr-test-writer" });
const cloudSchema = await writer.registerSchema({ name: "sensor_msgs/msg/PointCloud2",
  encoding: "ros2msg", data: new TextEncoder().encode(CLOUD_DEF) });
const odomSchema = await writer.registerSchema({ name: "nav_msgs/msg/Odometry",
  encoding: "ros2msg", data: new TextEncoder().encode(ODOM_DEF) });
const cloudChannel = await writer.registerChannel({ topic: "/os_cloud_node/points",
  schemaId: cloudSchema, messageEncoding: "cdr", metadata: new Map() });
const odomChannel = await writer.registerChannel({ topic: "/odom", schemaId: odomSchema,
  messageEncoding: "cdr", metadata: new Map() });
const tfSchema = await writer.registerSchema({ name: "tf2_msgs/msg/TFMessage",
  encoding: "ros2msg", data: new TextEncoder().encode(TF_DEF) });
const tfChannel = await writer.registerChannel({ topic: "/tf", schemaId: tfSchema,
  messageEncoding: "cdr", metadata: new Map() });
const tfStaticChannel = await writer.registerChannel({ topic: "/tf_static", schemaId: tfSchema,
  messageEncoding: "cdr", metadata: new Map() });
const tfWriter = new MessageWriter(parse(TF_DEF, { ros2: true }));
const cloudWriter = new MessageWriter(parse(CLOUD_DEF, { ros2: true }));
const odomWriter = new MessageWriter(parse(ODOM_DEF, { ros2: true }));

// Messages in log-time order, as a recorder writes them.
const events = [];
for (let i = 0; i < S.NUM_CLOUDS; ++i) events.push({ t: S.cloudStampNs(i), cloud: i });
for (let j = 0; j < S.NUM_POSES; ++j) events.push({ t: S.poseStampNs(j), pose: j });
events.sort((a, b) => (a.t < b.t ? -1 : a.t > b.t ? 1 : 0));
let seq = 0;
{
  const s = S.splitNs(S.poseStampNs(0));
  const data = tfWriter.writeMessage({ transforms: [{
    header: { stamp: { sec: s.sec, nanosec: s.nsec }, frame_id: "base_link" },
    child_frame_id: "os_sensor",
    transform: { translation: { x: 0, y: 0, z: S.SENSOR_Z }, rotation: { x: 0, y: 0, z: 0, w: 1 } },
  }] });
  await writer.addMessage({ channelId: tfStaticChannel, sequence: seq++, logTime: S.poseStampNs(0),
    publishTime: S.poseStampNs(0), data });
}
for (const e of events) {
  if (e.cloud !== undefined) {
    const s = S.cloudStamp(e.cloud);
    const data = cloudWriter.writeMessage({
      header: { stamp: { sec: s.sec, nanosec: s.nsec }, frame_id: "os_sensor" },
      height: S.HEIGHT, width: S.WIDTH,
      fields: S.FIELDS.map(([name, offset, datatype]) => ({ name, offset, datatype, count: 1 })),
      is_bigendian: false, point_step: S.POINT_STEP, row_step: S.POINT_STEP * S.WIDTH,
      data: new Uint8Array(S.cloudData(e.cloud)), is_dense: false,
    });
    await writer.addMessage({ channelId: cloudChannel, sequence: seq++, logTime: e.t,
      publishTime: e.t, data });
  } else {
    const p = S.pose(e.pose);
    const s = S.splitNs(e.t);
    const zeros = new Array(36).fill(0);
    const data = odomWriter.writeMessage({
      header: { stamp: { sec: s.sec, nanosec: s.nsec }, frame_id: "odom" },
      child_frame_id: "base_link",
      pose: { pose: { position: { x: p.x, y: p.y, z: p.z },
        orientation: { x: p.qx, y: p.qy, z: p.qz, w: p.qw } }, covariance: zeros },
      twist: { twist: { linear: { x: 2, y: 0, z: 0 }, angular: { x: 0, y: 0, z: 0.1 } },
        covariance: zeros },
    });
    await writer.addMessage({ channelId: odomChannel, sequence: seq++, logTime: e.t,
      publishTime: e.t, data });
    const tf = tfWriter.writeMessage({ transforms: [{
      header: { stamp: { sec: s.sec, nanosec: s.nsec }, frame_id: "odom" },
      child_frame_id: "base_link",
      transform: { translation: { x: p.x, y: p.y, z: p.z },
        rotation: { x: p.qx, y: p.qy, z: p.qz, w: p.qw } },
    }] });
    await writer.addMessage({ channelId: tfChannel, sequence: seq++, logTime: e.t,
      publishTime: e.t, data: tf });
  }
}
await writer.end();
await handle.close();
