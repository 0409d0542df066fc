"""Reads a .wpilog with WPILib's own reader (robotpy-wpiutil's DataLogReader), independently of
phil's Rust reader, and prints one JSON object: per entry its type, record count, and the values
of the entries AdvantageScope plots (struct:Pose2d decoded with its published schema's layout,
doubles, int64s, strings), so the Rust test can compare them bit for bit (JSON floats are
Python's repr: exact).

usage: wpilog_read.py FILE
"""

import json
import struct
import sys

from wpiutil.log import DataLogReader


def main():
    reader = DataLogReader(sys.argv[1])
    if not reader.isValid():
        print(json.dumps({"valid": False}))
        return 1
    entries = {}
    out = {"valid": True, "version": reader.getVersion(), "extra_header": reader.getExtraHeader(),
           "entries": {}}
    for rec in reader:
        if rec.isStart():
            d = rec.getStartData()
            entries[d.entry] = (d.name, d.type)
            out["entries"].setdefault(d.name, {"type": d.type, "count": 0, "values": []})
            continue
        if rec.isControl():
            continue
        name, typ = entries[rec.getEntry()]
        e = out["entries"][name]
        e["count"] += 1
        if typ == "struct:Pose2d":
            v = [repr(x) for x in struct.unpack("<3d", bytes(rec.getRaw()))]
        elif typ == "double":
            v = repr(rec.getDouble())
        elif typ == "int64":
            v = rec.getInteger()
        elif typ == "int64[]":
            v = list(rec.getIntegerArray())
        elif typ in ("string", "structschema"):
            v = bytes(rec.getRaw()).decode()
        else:
            v = None
        if v is not None:
            e["values"].append([rec.getTimestamp(), v])
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
