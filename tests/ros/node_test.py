#!/usr/bin/python3
"""hitpr_ros against a real roscore and a real hitpr-server (the shipped model): a ROS 1 bag of a
synthetic drive with a revisit (written by python3-rosbag as an Ouster driver records it: 48-byte
points with NaN returns, is_dense false, nav_msgs/Odometry beside it) is played with `rosbag
play`; the node adds a place every 2.5 m and publishes every verified loop closure. Checks the
closures received on /hitpr_ros/loop_closures (decoded from the wire here, by the message
definition): the second lap's clouds close on the first lap's places, about 35 s earlier, with a
relative pose near the identity. Usage: node_test.py SOURCE_DIR BIN_DIR"""
import math, os, shutil, signal, socket, struct, subprocess, sys, tempfile, time

source, bindir = sys.argv[1], os.path.abspath(sys.argv[2])


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decode_loop_closure(b):
    """hitpr_ros/LoopClosure, ROS 1 serialisation (ros/msg/LoopClosure.msg)."""
    at = 0

    def take(fmt):
        nonlocal at
        v = struct.unpack_from("<" + fmt, b, at)
        at += struct.calcsize("<" + fmt)
        return v

    def string():
        (n,) = take("I")
        return take("%ds" % n)[0].decode()

    m = {}
    (m["verdict"],) = take("B")
    sec, nsec = take("II")
    m["stamp"] = sec + nsec / 1e9
    m["frame_id"], m["map"] = string(), string()
    (m["place_id"],) = take("Q")
    m["place_session"] = string()
    (m["place_timestamp"],) = take("d")
    (m["place_has_pose"],) = take("B")
    m["place_pose"] = take("7d")
    m["relative_pose"] = take("7d")
    m["covariance"] = take("36d")
    m["score"], m["fitness"], m["rmse"], m["overlap"], m["ambiguity"] = take("5f")
    assert at == len(b), "%d bytes left over" % (len(b) - at)
    return m


work = tempfile.mkdtemp(prefix="hitpr_ros_test_")
procs = []
ros_port, hitpr_port = free_port(), free_port()
env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:%d" % ros_port, ROS_HOME=work,
           ROS_LOG_DIR=os.path.join(work, "roslog"), ROS_IP="127.0.0.1")
os.environ.update(env)


def start(name, cmd):
    log = open(os.path.join(work, name + ".log"), "w")
    p = subprocess.Popen(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT,
                         start_new_session=True)
    procs.append((name, p))
    return p


ok = False
try:
    drive = os.path.join(work, "drive")
    os.makedirs(drive)
    subprocess.run([os.path.join(bindir, "hitpr-cloud"), "synth-drive", drive], check=True)
    bag = os.path.join(work, "drive.bag")
    subprocess.run(["/usr/bin/python3", os.path.join(source, "tests/bag/write_ros1.py"), bag,
                    "--drive", drive], check=True)

    start("roscore", ["roscore", "-p", str(ros_port)])
    start("hitpr-server", [os.path.join(bindir, "hitpr-server"), "--listen",
                           "127.0.0.1:%d" % hitpr_port, "--metrics-listen", "",
                           "--data-dir", os.path.join(work, "data")])
    subprocess.run([os.path.join(bindir, "hitpr"), "--server", "127.0.0.1:%d" % hitpr_port,
                    "health", "--wait", "120"], check=True)
    import rospy
    for _ in range(100):  # roscore up
        try:
            rospy.get_master().getPid()
            break
        except Exception:
            time.sleep(0.2)
    start("hitpr_ros", [os.path.join(bindir, "hitpr_ros"), "points:=/os_cloud_node/points",
                        "_server:=127.0.0.1:%d" % hitpr_port, "_map:=robot", "_every_m:=2.5",
                        "_exclude_recent_s:=20", "_queue:=100", "_session:=drive",
                        "_closures_per_cloud:=3"])

    closures = []
    rospy.init_node("hitpr_ros_test", anonymous=True, disable_signals=True)
    rospy.Subscriber("/hitpr_ros/loop_closures", rospy.AnyMsg,
                     lambda msg: closures.append(decode_loop_closure(msg._buff)))
    # Both ends connected before the bag plays: the node's subscription and our listener.
    for _ in range(200):
        pubs = [t for t, _ in rospy.get_published_topics() if t == "/hitpr_ros/loop_closures"]
        if pubs:
            break
        time.sleep(0.1)
    time.sleep(1.0)
    subprocess.run(["rosbag", "play", "-q", "-r", "2", "--wait-for-subscribers", "-d", "1", bag],
                   env=env, check=True, timeout=300)
    # The worker finishes the last keyframes (query, verify, add).
    deadline = time.time() + 120
    last = -1
    while time.time() < deadline:
        time.sleep(2)
        places = subprocess.run([os.path.join(bindir, "hitpr"), "--server",
                                 "127.0.0.1:%d" % hitpr_port, "maps"],
                                capture_output=True, text=True).stdout
        line = [l for l in places.splitlines() if l.startswith("robot ")]
        n = int(line[0].split()[1]) if line else 0
        if n == 43 or n == last:
            break
        last = n
    print("places in map 'robot': %d" % n)
    for c in closures:
        print("closure: cloud %.1f -> place %d (%s, %.1f), fitness %.2f rmse %.2f, relative x %.2f y %.2f"
              % (c["stamp"], c["place_id"], c["place_session"], c["place_timestamp"], c["fitness"],
                 c["rmse"], c["relative_pose"][0], c["relative_pose"][1]))
    assert n == 43, "the node added %d places; the bag has 43 clouds 4 m apart" % n
    # Ground truth: the drive's pose at each stamp (x, y, yaw).
    truth = {}
    for line in open(os.path.join(drive, "poses.tum")):
        t, x, y, _, qx, qy, qz, qw = map(float, line.split())
        truth[round(t + 0.01, 2)] = (x, y, 2 * math.atan2(qz, qw))  # the later sample of each
    revisits = set()
    for c in closures:
        assert c["verdict"] == 1 and c["map"] == "robot" and c["frame_id"] == "os_sensor", c
        assert c["place_session"] == "drive" and c["place_has_pose"] == 1, c
        assert c["stamp"] - c["place_timestamp"] >= 20, c  # exclude_recent_s
        # The relative pose against the ground truth: the query's pose in the place's frame.
        px, py, pyaw = truth[round(c["place_timestamp"], 2)]
        qx_, qy_, qyaw = truth[round(c["stamp"], 2)]
        dx, dy = qx_ - px, qy_ - py
        tx = math.cos(pyaw) * dx + math.sin(pyaw) * dy
        ty = -math.sin(pyaw) * dx + math.cos(pyaw) * dy
        rx, ry = c["relative_pose"][0], c["relative_pose"][1]
        assert math.hypot(rx - tx, ry - ty) < 0.5, (c, tx, ty)
        ryaw = 2 * math.atan2(c["relative_pose"][5], c["relative_pose"][6])
        assert abs(math.remainder(ryaw - (qyaw - pyaw), 2 * math.pi)) < 0.05, (c, qyaw - pyaw)
        assert c["covariance"][0] > 0 and c["covariance"][35] > 0, c
        revisits.add(round(c["stamp"]))
    # Up to 3 per cloud (closures_per_cloud): the same spot and verified neighbours 4 m along,
    # each with its own relative pose, checked above.
    assert len(revisits) >= 6, "only %d of the 8 revisiting clouds closed a loop" % len(revisits)
    assert len(closures) <= 3 * len(revisits), "more than closures_per_cloud per cloud"
    assert any(abs(c["stamp"] - c["place_timestamp"] - 35) > 0.5 for c in closures), \
        "no neighbour closure: the relative pose was only checked near the identity"
    ok = True
    print("hitpr_ros node test OK: %d loop closures" % len(closures))
finally:
    for name, p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    if not ok:
        for name, _ in procs:
            print("---- %s.log" % name)
            print(open(os.path.join(work, name + ".log")).read()[-4000:])
    shutil.rmtree(work, ignore_errors=True)
sys.exit(0 if ok else 1)
