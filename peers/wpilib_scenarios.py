#!/usr/bin/env python3
"""Side-by-side peer: WPILib's pose estimators on phil's scenario inputs.

    python peers/wpilib_scenarios.py inputs.json

inputs.json (`phil-wpilib-scenarios-v1`, written by `phil_tools::scenarios::wpilib_input`; the
scenario suite `tools/tests/scenarios.rs` writes it to a temp dir and runs this script) holds,
per scenario, the drive kind, the geometry, the start pose and one entry per drive sample in
the order phil received them: the stamp `t_s`, the gyro yaw read with it (`gyro_yaw_rad`), the
drive reading and the truth `[x, y, yaw]`.

Each scenario runs through the WPILib estimator a robot with that drivetrain would use, fed with
`updateWithTime(t_s, gyroAngle, positions)` at every drive sample:

* differential: `DifferentialDrivePoseEstimator(DifferentialDriveKinematics(track))`, the wheel
  distances;
* swerve: `SwerveDrive4PoseEstimator(SwerveDrive4Kinematics(module translations))`,
  `SwerveModulePosition(distance, Rotation2d(angle))`;
* mecanum: `MecanumDrivePoseEstimator(MecanumDriveKinematics(fl, fr, rl, rr))` with the four wheel
  distances, from the truth's body travel (`∫vx, ∫vy, ∫ω`) through the kinematics' own
  `toWheelSpeeds` (linear, so distances convert like speeds). phil gets each mecanum wheel as a
  module (its contact point's motion; see `tools/src/scenarios.rs`);
* chassis speeds only: WPILib has no estimator for them, so the pose is integrated with
  `Pose2d.exp(Twist2d(vx·dt, vy·dt, dθ))`, the speeds the mean of the interval's two samples and
  dθ the gyro's change (the speeds' ω when there is no gyro yet).

WPILib needs a gyro angle on every update: when the scenario's gyro is absent or has stopped, the
last known angle is fed (what WPILib robot code does: the gyro object keeps returning its last
value); before any, 0. A drive sample not newer than the last one fed is skipped (WPILib assumes
time moves forward, as it does in a robot loop). Nothing else is done for WPILib that robot code
would do on top (no `resetPosition` at an encoder reset or a gyro re-zero): it gets the inputs.

Prints a line per scenario, then one JSON object (`phil-wpilib-scenarios-out-v1`) as the last
line: per scenario the estimator, `poses` (`[sample index, x, y, yaw]` after each update),
`final_pose`, `final_error_m`, `rmse_m`, `max_m`, `final_yaw_deg`; non-finite numbers as null.
"""

import json
import math
import sys

from wpimath.estimator import (
    DifferentialDrivePoseEstimator,
    MecanumDrivePoseEstimator,
    SwerveDrive4PoseEstimator,
)
from wpimath.geometry import Pose2d, Rotation2d, Translation2d, Twist2d
from wpimath.kinematics import (
    ChassisSpeeds,
    DifferentialDriveKinematics,
    MecanumDriveKinematics,
    MecanumDriveWheelPositions,
    SwerveDrive4Kinematics,
    SwerveModulePosition,
)


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def finite(v):
    return v if math.isfinite(v) else None


class Gyro:
    """The last known gyro angle (0 before any)."""

    def __init__(self):
        self.yaw = None

    def read(self, sample):
        if sample["gyro_yaw_rad"] is not None:
            self.yaw = sample["gyro_yaw_rad"]
        return Rotation2d(self.yaw if self.yaw is not None else 0.0)


def differential(sc, start):
    kin = DifferentialDriveKinematics(sc["track_width_m"])
    est = None
    gyro = Gyro()

    def update(s):
        nonlocal est
        g = gyro.read(s)
        if est is None:
            est = DifferentialDrivePoseEstimator(kin, g, s["left_m"], s["right_m"], start)
            return est.getEstimatedPosition()
        return est.updateWithTime(s["t_s"], g, s["left_m"], s["right_m"])

    return "wpimath.estimator.DifferentialDrivePoseEstimator", update


def swerve(sc, start):
    kin = SwerveDrive4Kinematics(*[Translation2d(x, y) for x, y in sc["module_positions_m"]])
    est = None
    gyro = Gyro()

    def update(s):
        nonlocal est
        g = gyro.read(s)
        pos = tuple(SwerveModulePosition(d, Rotation2d(a)) for d, a in s["modules"])
        if est is None:
            est = SwerveDrive4PoseEstimator(kin, g, pos, start)
            return est.getEstimatedPosition()
        return est.updateWithTime(s["t_s"], g, pos)

    return "wpimath.estimator.SwerveDrive4PoseEstimator", update


def mecanum(sc, start):
    kin = MecanumDriveKinematics(*[Translation2d(x, y) for x, y in sc["module_positions_m"]])
    est = None
    gyro = Gyro()

    def update(s):
        nonlocal est
        g = gyro.read(s)
        w = kin.toWheelSpeeds(ChassisSpeeds(*s["body_travel"]))
        pos = MecanumDriveWheelPositions()
        pos.frontLeft, pos.frontRight = w.frontLeft, w.frontRight
        pos.rearLeft, pos.rearRight = w.rearLeft, w.rearRight
        if est is None:
            est = MecanumDrivePoseEstimator(kin, g, pos, start)
            return est.getEstimatedPosition()
        return est.updateWithTime(s["t_s"], g, pos)

    return "wpimath.estimator.MecanumDrivePoseEstimator", update


def chassis_speeds(sc, start):
    pose = start
    last = None
    gyro = Gyro()

    def update(s):
        nonlocal pose, last
        yaw_known = gyro.yaw is not None or s["gyro_yaw_rad"] is not None
        g = gyro.read(s).radians()
        if last is not None:
            ls, lg, lknown = last
            dt = s["t_s"] - ls["t_s"]
            vx = 0.5 * (ls["vx_mps"] + s["vx_mps"])
            vy = 0.5 * (ls["vy_mps"] + s["vy_mps"])
            if lknown:
                dth = g - lg
            else:
                dth = 0.5 * (ls["omega_rad_s"] + s["omega_rad_s"]) * dt
            pose = pose.exp(Twist2d(vx * dt, vy * dt, dth))
        last = (s, g, yaw_known)
        return pose

    return "Pose2d.exp(Twist2d) with the gyro's heading", update


ESTIMATORS = {
    "differential": differential,
    "swerve": swerve,
    "mecanum": mecanum,
    "chassis_speeds": chassis_speeds,
}


def run(sc):
    sx, sy, syaw = sc["start"]
    start = Pose2d(sx, sy, Rotation2d(syaw))
    name, update = ESTIMATORS[sc["drive"]](sc, start)
    poses = []
    last_t = None
    for i, s in enumerate(sc["samples"]):
        if last_t is not None and s["t_s"] <= last_t:
            continue
        last_t = s["t_s"]
        p = update(s)
        poses.append((i, p.X(), p.Y(), p.rotation().radians()))
    se = mx = fin = fin_yaw = 0.0
    for i, x, y, yaw in poses:
        tx, ty, tyaw = sc["samples"][i]["truth"]
        e = math.hypot(x - tx, y - ty)
        e = e if math.isfinite(e) else math.inf
        se += e * e
        mx = max(mx, e)
        fin = e
        fin_yaw = abs(math.degrees(wrap(yaw - tyaw))) if math.isfinite(yaw) else math.inf
    n = max(len(poses), 1)
    last = poses[-1] if poses else (None, math.nan, math.nan, math.nan)
    return {
        "estimator": name,
        "poses": [[i, finite(x), finite(y), finite(yaw)] for i, x, y, yaw in poses],
        "final_pose": [finite(v) for v in last[1:]],
        "final_error_m": finite(fin),
        "rmse_m": finite(math.sqrt(se / n)),
        "max_m": finite(mx),
        "final_yaw_deg": finite(fin_yaw),
    }


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__.split("\n\n")[1])
    path = sys.argv[1]
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"wpilib_scenarios: cannot read {path}: {e}")
    if doc.get("format") != "phil-wpilib-scenarios-v1":
        sys.exit(f"wpilib_scenarios: {path}: not a phil-wpilib-scenarios-v1 file")
    out = {}
    for sc in doc["scenarios"]:
        r = run(sc)
        out[sc["name"]] = r
        fe = r["final_error_m"]
        print(f"{sc['name']}: {r['estimator']}: final "
              f"{'inf' if fe is None else f'{fe:.4f}'} m")
    print(json.dumps({"format": "phil-wpilib-scenarios-out-v1", "scenarios": out},
                     allow_nan=False))


if __name__ == "__main__":
    main()
