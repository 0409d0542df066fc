#!/usr/bin/env python3
"""Side-by-side peer: WPILib's DifferentialDrivePoseEstimator on exactly phil's inputs.

    phil-eval DIR --export-inputs inputs.json
    python peers/wpilib_estimator.py inputs.json [--json] [--vision-latency-ms 50]

inputs.json (written by `phil-eval --export-inputs`) holds the converted, time-aligned inputs:
wheel distances with the IMU yaw interpolated to each wheel row, one camera pose fix per tag
detection with its 3x3 covariance, the start pose and the truth at the wheel rows. This script
feeds them to WPILib in arrival order (a fix arrives `--vision-latency-ms` after its exposure,
as in phil-eval) with `addVisionMeasurement(pose, timestamp, stdDevs)`, stdDevs being the square
roots of the fix covariance's diagonal, and WPILib's default state std devs (0.02 m, 0.02 m,
0.01 rad). It prints errors against the truth, and with --json one JSON object as the last line,
in phil-eval's shape (position_rmse_m, position_max_m, final_error_m, heading_rmse_deg, baseline,
rejected).

`--max-distance-m D` drops fixes farther than D from the current estimate before they reach
WPILib (its documentation recommends ~1 m); off by default, so WPILib sees every fix.
"""

import argparse
import json
import math
import sys

from wpimath.estimator import DifferentialDrivePoseEstimator
from wpimath.geometry import Pose2d, Rotation2d
from wpimath.kinematics import DifferentialDriveKinematics

# Stamps are shifted so that WPILib sees positive times (trial time may start below 0).
TIME_OFFSET_S = 10.0


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def errors(est, truth):
    n = min(len(est), len(truth))
    if n == 0:
        return {"position_rmse_m": 0.0, "position_max_m": 0.0, "final_error_m": 0.0,
                "heading_rmse_deg": 0.0, "samples": 0}
    se = sh = mx = last = 0.0
    for e, t in zip(est[:n], truth[:n]):
        d = math.hypot(e[0] - t[0], e[1] - t[1])
        h = math.degrees(wrap(e[2] - t[2]))
        se += d * d
        sh += h * h
        mx = max(mx, d)
        last = d
    return {"position_rmse_m": round(math.sqrt(se / n), 6), "position_max_m": round(mx, 6),
            "final_error_m": round(last, 6), "heading_rmse_deg": round(math.sqrt(sh / n), 6),
            "samples": n}


def dead_reckoning(doc):
    """The README's baseline on the exported rows (wheels + IMU yaw), for reference."""
    odo, start = doc["odometry"], doc["start"]
    if not odo or odo[0]["gyro_yaw_rad"] is None:
        return None
    g0 = odo[0]["gyro_yaw_rad"]
    x, y = start["x"], start["y"]
    heading = [start["yaw"] + r["gyro_yaw_rad"] - g0 for r in odo]
    out = [(x, y, heading[0])]
    for k in range(1, len(odo)):
        a, b = odo[k - 1], odo[k]
        ds = 0.5 * ((b["left_m"] - a["left_m"]) + (b["right_m"] - a["right_m"]))
        hm = 0.5 * (heading[k - 1] + heading[k])
        x += ds * math.cos(hm)
        y += ds * math.sin(hm)
        out.append((x, y, heading[k]))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", help="JSON written by phil-eval --export-inputs")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--vision-latency-ms", type=float, default=50.0)
    ap.add_argument("--max-distance-m", type=float, default=None)
    args = ap.parse_args()

    try:
        with open(args.inputs) as f:
            doc = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"wpilib_estimator: cannot read {args.inputs}: {e}")
    if doc.get("format") != "phil-eval-inputs-v1":
        sys.exit(f"wpilib_estimator: {args.inputs}: not a phil-eval-inputs-v1 file")
    odo = doc["odometry"]
    if not odo:
        sys.exit(f"wpilib_estimator: {args.inputs}: no odometry rows")
    have_gyro = odo[0]["gyro_yaw_rad"] is not None
    track = doc["track_width_m"]

    def gyro_angle(row):
        if have_gyro:
            return Rotation2d(row["gyro_yaw_rad"])
        # No IMU yaw: heading from the wheels, as WPILib would have to.
        return Rotation2d((row["right_m"] - row["left_m"]) / track)

    start = doc["start"]
    first = odo[0]
    est = DifferentialDrivePoseEstimator(
        DifferentialDriveKinematics(track),
        gyro_angle(first),
        first["left_m"],
        first["right_m"],
        Pose2d(start["x"], start["y"], Rotation2d(start["yaw"])),
        (0.02, 0.02, 0.01),
        (0.1, 0.1, 0.1),
    )
    # Arrival order: wheel rows at their stamp, fixes `latency` after exposure.
    latency = args.vision_latency_ms / 1000.0
    events = [(r["t"], 0, i) for i, r in enumerate(odo)]
    events += [(v["t"] + latency, 1, i) for i, v in enumerate(doc["vision"])]
    events.sort(key=lambda e: (e[0], e[1]))

    poses = [None] * len(odo)
    rejected = {}
    current = Pose2d(start["x"], start["y"], Rotation2d(start["yaw"]))
    t_first = odo[0]["t"]
    for _, kind, i in events:
        if kind == 0:
            r = odo[i]
            current = est.updateWithTime(r["t"] + TIME_OFFSET_S, gyro_angle(r), r["left_m"], r["right_m"])
            poses[i] = (current.X(), current.Y(), current.rotation().radians())
        else:
            v = doc["vision"][i]
            key = f"camera_{v['camera']}"
            rejected.setdefault(key, 0)
            if v["t"] < t_first:
                rejected[key] += 1  # before the start: nothing to correct yet
                continue
            if args.max_distance_m is not None and math.hypot(
                    v["x"] - current.X(), v["y"] - current.Y()) > args.max_distance_m:
                rejected[key] += 1
                continue
            c = v["cov"]
            std = (math.sqrt(max(c[0], 1e-12)), math.sqrt(max(c[4], 1e-12)), math.sqrt(max(c[8], 1e-12)))
            est.addVisionMeasurement(Pose2d(v["x"], v["y"], Rotation2d(v["yaw"])), v["t"] + TIME_OFFSET_S, std)

    truth = [tuple(t) for t in doc["truth"]]
    out = errors([p for p in poses if p is not None], truth)
    dr = dead_reckoning(doc)
    out["baseline"] = errors(dr, truth) if dr is not None else None
    out["rejected"] = rejected
    out["trial"] = doc.get("trial")
    out["estimator"] = "wpimath.estimator.DifferentialDrivePoseEstimator"
    print(f"trial {doc.get('trial')}: WPILib DifferentialDrivePoseEstimator: position RMSE "
          f"{out['position_rmse_m']:.4f} m, max {out['position_max_m']:.4f} m, final "
          f"{out['final_error_m']:.4f} m, heading RMSE {out['heading_rmse_deg']:.3f} deg "
          f"({len(doc['vision'])} fixes)")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
