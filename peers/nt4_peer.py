"""WPILib's own ntcore (PyPI pyntcore) as phil's NT4 peer: the server robot code runs, and a
client like a dashboard or robot code on another machine.

    nt4_peer.py server --port P [--watch /phil/pose]
    nt4_peer.py subscribe --port P [--table /phil]

Both print one JSON object per line on stdout and run until stdin closes (the Rust tests hold
it open), then print a last `summary` line and exit.

server: starts an ntcore NT4 server on 127.0.0.1:P and prints `ready` with `nt_minus_monotonic_us`
(the server clock minus CLOCK_MONOTONIC, measured in-process, so a test can check timestamps
against the truth). With --watch, a subscriber inside the server prints each struct:Pose2d value
as it arrives (`pose`, with the local CLOCK_MONOTONIC arrival time `mono_us`).

subscribe: a separate ntcore client on 127.0.0.1:P that subscribes to `<table>/pose` as
struct:Pose2d with `wpimath.geometry.Pose2d` (sendAll: every value, not only the latest), to the
same topic as raw bytes, and to `<table>/health/nt_server_offset_us` and `nt_rtt_us`; prints
`connected`, then each `pose` (x, y, rot, server_us), `raw_pose` (the struct's three doubles),
`offset` and `rtt`; the summary lists the `/.schema/` topics and their contents.
"""

import argparse
import json
import os
import select
import struct
import sys
import tempfile
import time

import ntcore
from wpimath.geometry import Pose2d


def out(obj):
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def mono_us():
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000


def nt_minus_monotonic_us():
    """Server clock minus CLOCK_MONOTONIC: the tightest of a few back-to-back readings."""
    best = None
    for _ in range(50):
        a = mono_us()
        n = ntcore._now()
        b = mono_us()
        if best is None or b - a < best[0]:
            best = (b - a, n - (a + b) // 2)
    return best[1]


def stdin_open(timeout_s):
    """False once stdin reached EOF (the test is done with us)."""
    r, _, _ = select.select([sys.stdin], [], [], timeout_s)
    if r:
        return os.read(sys.stdin.fileno(), 4096) != b""
    return True


def bits(*xs):
    """Each double's IEEE-754 bits as an integer: exact through any JSON parser."""
    return [struct.unpack("<Q", struct.pack("<d", x))[0] for x in xs]


def pose_line(v):
    x, y, rot = v.value.X(), v.value.Y(), v.value.rotation().radians()
    return {
        "event": "pose",
        "x": x,
        "y": y,
        "rot": rot,
        "bits": bits(x, y, rot),
        "server_us": v.serverTime,
        "mono_us": mono_us(),
    }


def run_server(args):
    inst = ntcore.NetworkTableInstance.create()
    persist = os.path.join(tempfile.mkdtemp(prefix="phil-nt4-"), "networktables.json")
    inst.startServer(persist, "127.0.0.1", args.port3, args.port)
    sub = None
    if args.watch:
        opts = ntcore.PubSubOptions(sendAll=True, keepDuplicates=True, pollStorage=10000)
        sub = inst.getStructTopic(args.watch, Pose2d).subscribe(Pose2d(), opts)
    out({"event": "ready", "port": args.port, "nt_minus_monotonic_us": nt_minus_monotonic_us()})
    n = 0
    while stdin_open(0.002):
        if sub is not None:
            for v in sub.readQueue():
                out(pose_line(v))
                n += 1
    out({"event": "summary", "poses": n})
    inst.stopServer()


def run_subscribe(args):
    inst = ntcore.NetworkTableInstance.create()
    inst.startClient4("phil-peer")
    inst.setServer("127.0.0.1", args.port)
    opts = ntcore.PubSubOptions(sendAll=True, keepDuplicates=True, pollStorage=10000)
    table = args.table.rstrip("/")
    pose = inst.getStructTopic(table + "/pose", Pose2d).subscribe(Pose2d(), opts)
    # The same topic as bytes: Rotation2d keeps cos/sin, so rotation().radians() can differ from
    # the published double in the last bit; the raw struct shows what was sent.
    raw_pose = inst.getRawTopic(table + "/pose").subscribe("struct:Pose2d", b"", opts)
    offset = inst.getIntegerTopic(table + "/health/nt_server_offset_us").subscribe(0, opts)
    rtt = inst.getIntegerTopic(table + "/health/nt_rtt_us").subscribe(0, opts)
    field_type = inst.getStringTopic(table + "/Field/.type").subscribe("")
    robot = inst.getDoubleArrayTopic(table + "/Field/Robot").subscribe([])
    awake = inst.getBooleanTopic(table + "/health/cpus_held_awake").subscribe(False)
    schema_names = ["/.schema/struct:Pose2d", "/.schema/struct:Translation2d", "/.schema/struct:Rotation2d"]
    schemas = [inst.getRawTopic(n).subscribe("structschema", b"") for n in schema_names]
    connected = False
    n = 0
    while stdin_open(0.002):
        if not connected and inst.isConnected():
            connected = True
            out({"event": "connected"})
        for v in pose.readQueue():
            out(pose_line(v))
            n += 1
        for v in raw_pose.readQueue():
            x, y, rot = struct.unpack("<3d", bytes(v.value))
            out({"event": "raw_pose", "x": x, "y": y, "rot": rot, "bits": bits(x, y, rot),
                 "server_us": v.serverTime})
        for v in offset.readQueue():
            out({"event": "offset", "offset_us": v.value, "server_us": v.serverTime})
        for v in rtt.readQueue():
            out({"event": "rtt", "rtt_us": v.value, "server_us": v.serverTime})
    names = {}
    for name, sub in zip(schema_names, schemas):
        t = sub.getTopic()
        if t.exists():
            names[name] = {"type": t.getTypeString(), "value": bytes(sub.get()).decode(errors="replace")}
    out({
        "event": "summary",
        "poses": n,
        "schemas": names,
        "field_type": field_type.get(),
        "field_robot": list(robot.get()),
        "cpus_held_awake_type": awake.getTopic().getTypeString(),
    })


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=["server", "subscribe"])
    p.add_argument("--port", type=int, required=True, help="NT4 port")
    p.add_argument("--port3", type=int, default=0, help="NT3 port (server; 0 = any free port)")
    p.add_argument("--watch", default="", help="server: struct:Pose2d topic to print")
    p.add_argument("--table", default="/phil", help="subscribe: phil's table")
    args = p.parse_args()
    if args.mode == "server":
        run_server(args)
    else:
        run_subscribe(args)


if __name__ == "__main__":
    main()
