#!/usr/bin/env python3
"""Makes the interoperability fixtures of tests/data/ with independent tools.

Run once (CI does not need Python; the outputs are committed):

    python3 -m venv target/pyenv
    target/pyenv/bin/pip install mcap==1.6.0 rosbags==0.11.9 numpy zstandard
    target/pyenv/bin/python tests/data/make_fixtures.py

Writes
  python_json.mcap            MCAP with JSON messages, written by the Python `mcap` package
                              (zstd chunks): /vehicle/state 100 Hz, /vehicle/control 20 Hz,
                              plus an unrelated /camera/info channel that readers ignore.
  python_json.expected.json   the exact values written (Python floats; repr round-trips).
  rosbags_bag/                a rosbag2 directory (metadata.yaml + .mcap) written by the
                              `rosbags` package: nav_msgs/msg/Odometry on /odom (100 Hz) and
                              ackermann_msgs/msg/AckermannDriveStamped on /cmd (20 Hz).
  rosbags_bag.expected.json   the exact values written (float32 fields as their f32 value).
  putnam_park.csv             a TUM-format centre line (x_m, y_m, w_tr_right_m, w_tr_left_m,
                              z_m) of Putnam Park made from the two track bounds in
                              ../shared/realdata/, oriented in the IAC log's driving direction.
"""

import json
import math
import random
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin, Writer as BagWriter
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

HERE = Path(__file__).resolve().parent
# ../shared beside the repository (CI, main checkout) or two levels up (a worktree).
SHARED = next(p / "shared" for p in HERE.parents if (p / "shared" / "realdata").exists())


def python_json_mcap():
    rng = random.Random(7)
    state_schema = {"type": "object", "properties": {k: {"type": "number"} for k in
                    ["t", "x", "y", "psi", "vx", "vy", "yaw_rate", "ax", "ay"]}}
    control_schema = {"type": "object", "properties": {k: {"type": "number"} for k in
                      ["t", "steer", "accel_cmd", "pedal"]}}
    expected = {"state": [], "control": []}
    with open(HERE / "python_json.mcap", "wb") as f:
        w = McapWriter(f, compression=CompressionType.ZSTD, chunk_size=16 * 1024)
        w.start(profile="", library="python mcap fixture")
        s_id = w.register_schema("pitwall.vehicle.state", "jsonschema", json.dumps(state_schema).encode())
        c_id = w.register_schema("pitwall.vehicle.control", "jsonschema", json.dumps(control_schema).encode())
        o_id = w.register_schema("camera_info", "jsonschema", b'{"type":"object"}')
        s_ch = w.register_channel("/vehicle/state", "json", s_id)
        c_ch = w.register_channel("/vehicle/control", "json", c_id)
        o_ch = w.register_channel("/camera/info", "json", o_id)
        for k in range(300):
            t = k * 0.01
            m = {
                "t": t,
                "x": 100.0 * math.cos(0.05 * t) + rng.uniform(-1e-3, 1e-3),
                "y": 100.0 * math.sin(0.05 * t) + rng.uniform(-1e-3, 1e-3),
                "psi": math.atan2(math.sin(0.05 * t + 1.6), math.cos(0.05 * t + 1.6)),
                "vx": 5.0 + rng.random() / 3.0,
                "vy": rng.gauss(0.0, 0.1),
                "yaw_rate": 0.05 + rng.gauss(0.0, 1e-3),
            }
            if k % 2 == 0:
                m["ax"] = rng.gauss(0.0, 1.0)
                m["ay"] = rng.gauss(0.25, 0.1)
            if k == 10:
                m["comment"] = "a string member: readers must skip it"
            # The message's `t` wins over the MCAP log time (set 1 s later on purpose).
            log_time = round((t + 1.0) * 1e9)
            w.add_message(s_ch, log_time=log_time, data=json.dumps(m).encode(), publish_time=log_time)
            expected["state"].append(m)
            if k % 5 == 0:
                c = {"t": t, "steer": rng.uniform(-0.3, 0.3), "accel_cmd": rng.uniform(-8, 4)}
                if k % 10 == 0:
                    c["pedal"] = rng.uniform(-1, 1)
                w.add_message(c_ch, log_time=log_time, data=json.dumps(c).encode(), publish_time=log_time)
                expected["control"].append(c)
            if k % 50 == 0:
                w.add_message(o_ch, log_time=log_time, data=b'{"width": 640, "nested": {"a": [1, 2]}}',
                              publish_time=log_time)
        w.finish()
    (HERE / "python_json.expected.json").write_text(json.dumps(expected, indent=0))


ACKERMANN_DRIVE = """
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
"""
ACKERMANN_STAMPED = """
std_msgs/Header header
ackermann_msgs/AckermannDrive drive
"""


def rosbags_bag():
    rng = random.Random(11)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(ACKERMANN_DRIVE, "ackermann_msgs/msg/AckermannDrive"))
    types.update(get_types_from_msg(ACKERMANN_STAMPED, "ackermann_msgs/msg/AckermannDriveStamped"))
    ts.register(types)
    Odometry = ts.types["nav_msgs/msg/Odometry"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    PoseWithCovariance = ts.types["geometry_msgs/msg/PoseWithCovariance"]
    Pose = ts.types["geometry_msgs/msg/Pose"]
    Point = ts.types["geometry_msgs/msg/Point"]
    Quaternion = ts.types["geometry_msgs/msg/Quaternion"]
    TwistWithCovariance = ts.types["geometry_msgs/msg/TwistWithCovariance"]
    Twist = ts.types["geometry_msgs/msg/Twist"]
    Vector3 = ts.types["geometry_msgs/msg/Vector3"]
    Drive = ts.types["ackermann_msgs/msg/AckermannDrive"]
    DriveStamped = ts.types["ackermann_msgs/msg/AckermannDriveStamped"]

    out = HERE / "rosbags_bag"
    if out.exists():
        for p in out.iterdir():
            p.unlink()
        out.rmdir()
    expected = {"state": [], "control": []}
    sec0 = 1692117187
    with BagWriter(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        odom = w.add_connection("/odom", Odometry.__msgtype__, typestore=ts)
        cmd = w.add_connection("/cmd", DriveStamped.__msgtype__, typestore=ts)
        for k in range(100):
            ns = k * 10_000_000 + 123
            sec, nanosec = sec0 + ns // 1_000_000_000, ns % 1_000_000_000
            yaw = -math.pi + 2 * math.pi * rng.random()
            tilt = rng.uniform(-0.01, 0.01)  # small roll: yaw extraction must ignore it
            cr, sr = math.cos(tilt / 2), math.sin(tilt / 2)
            cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
            q = (sr * cy, sr * sy, cr * sy, cr * cy)  # roll about x, then yaw about z
            pos = (rng.uniform(-500, 500), rng.uniform(-500, 500), 0.0)
            lin = (rng.uniform(0, 80), rng.gauss(0, 0.5), 0.0)
            wz = rng.gauss(0, 0.3)
            msg = Odometry(
                header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id="map"),
                child_frame_id="base_link",
                pose=PoseWithCovariance(
                    pose=Pose(position=Point(x=pos[0], y=pos[1], z=pos[2]),
                              orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
                    covariance=np.zeros(36)),
                twist=TwistWithCovariance(
                    twist=Twist(linear=Vector3(x=lin[0], y=lin[1], z=lin[2]), angular=Vector3(x=0.0, y=0.0, z=wz)),
                    covariance=np.zeros(36)),
            )
            w.write(odom, sec * 1_000_000_000 + nanosec, ts.serialize_cdr(msg, Odometry.__msgtype__))
            qx, qy, qz, qw = q
            expected["state"].append({
                "sec": sec, "nanosec": nanosec, "x": pos[0], "y": pos[1],
                "psi": math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)),
                "vx": lin[0], "vy": lin[1], "yaw_rate": wz,
            })
            if k % 5 == 0:
                steer = float(np.float32(rng.uniform(-0.4, 0.4)))
                acc = float(np.float32(rng.uniform(-9, 5)))
                d = DriveStamped(
                    header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id="base_link"),
                    drive=Drive(steering_angle=steer, steering_angle_velocity=0.0, speed=float(np.float32(lin[0])),
                                acceleration=acc, jerk=0.0),
                )
                w.write(cmd, sec * 1_000_000_000 + nanosec, ts.serialize_cdr(d, DriveStamped.__msgtype__))
                expected["control"].append({"sec": sec, "nanosec": nanosec, "steer": steer, "accel_cmd": acc})
    (HERE / "rosbags_bag.expected.json").write_text(json.dumps(expected, indent=0))


def polyline_resample(p, step):
    d = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))]
    s = np.arange(0.0, d[-1], step)
    return np.stack([np.interp(s, d, p[:, j]) for j in range(p.shape[1])], axis=1)


def putnam_centre_line():
    rd = SHARED / "realdata"
    inner = np.loadtxt(rd / "putnam_inner_bound.csv", delimiter=",")
    outer = np.loadtxt(rd / "putnam_outer_bound.csv", delimiter=",")
    # Close both bounds and resample them at 0.5 m.
    inner = polyline_resample(np.vstack([inner, inner[:1]]), 0.5)
    outer = polyline_resample(np.vstack([outer, outer[:1]]), 0.5)
    # Centre: midpoint between each inner point and its nearest outer point, iterated once
    # from the outer side too (average), so neither bound dominates in tight corners.
    def nearest(a, b):
        idx = np.empty(len(a), dtype=int)
        for i in range(0, len(a), 512):
            d2 = ((a[i:i + 512, None, :2] - b[None, :, :2]) ** 2).sum(-1)
            idx[i:i + 512] = d2.argmin(1)
        return idx
    j = nearest(inner, outer)
    centre = 0.5 * (inner + outer[j])
    centre = polyline_resample(np.vstack([centre, centre[:1]]), 5.0)
    # Smooth lightly (circular moving average over 5 points = 25 m) against pairing noise.
    k = 2
    centre = np.stack([np.convolve(np.r_[c[-k:], c, c[:k]], np.ones(2 * k + 1) / (2 * k + 1), "valid")
                       for c in centre.T], axis=1)
    # Orient with the IAC log: the car's displacement must follow the point order.
    log = np.loadtxt(rd / "Putnam_park2023_run4_2.csv", delimiter=",", comments="#")
    xy = log[::25, 1:3]
    ci = nearest(xy, centre)
    steps = np.diff(ci)
    n = len(centre)
    steps = (steps + n // 2) % n - n // 2
    if steps.sum() < 0:
        centre = centre[::-1]
    # Widths: distance from each centre point to the nearest point of each bound, split into
    # left and right by the side (cross product with the tangent).
    tang = np.roll(centre[:, :2], -1, 0) - np.roll(centre[:, :2], 1, 0)
    tang /= np.linalg.norm(tang, axis=1)[:, None]
    def side_width(bound):
        jj = nearest(centre, bound)
        v = bound[jj, :2] - centre[:, :2]
        cross = tang[:, 0] * v[:, 1] - tang[:, 1] * v[:, 0]
        return np.hypot(v[:, 0], v[:, 1]), np.sign(cross)
    wi, si = side_width(inner)
    wo, so = side_width(outer)
    left = np.where(si > 0, wi, wo)
    right = np.where(si > 0, wo, wi)
    lines = ["# x_m,y_m,w_tr_right_m,w_tr_left_m,z_m"]
    for (x, y, z), r, l in zip(centre, right, left):
        lines.append(f"{x:.3f},{y:.3f},{r:.3f},{l:.3f},{z:.3f}")
    (HERE / "putnam_park.csv").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    python_json_mcap()
    rosbags_bag()
    putnam_centre_line()
    for p in sorted(HERE.rglob("*")):
        if p.is_file():
            print(f"{p.relative_to(HERE)}: {p.stat().st_size} bytes")
