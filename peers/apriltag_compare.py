#!/usr/bin/env python3
"""Side-by-side peer: WPILib's AprilTag detector (PyPI `robotpy-apriltag`) on phil's frames.

    python peers/apriltag_compare.py FRAMES_DIR [--settings tuned|wpilib] [--decimate 1]
                                     [--max-hamming 1] [--white-black 30] [--sharpening 0.25]
                                     [--no-refine-edges] [--repeat N]
                                     [--pose --fx F --fy F --cx C --cy C --tag-size M]

Reads every binary PGM (P5) in FRAMES_DIR in name order and prints one JSON object per frame:
`{"file", "detections": [{"id", "hamming", "margin", "corners": [[x, y] x 4]}], "detect_ms"}`,
then a last line `{"summary": {...}}` with the mean and median time per frame.

Corners are WPILib's own, unchanged: `getCorner(i)` for i = 0..3 (bottom-left, bottom-right,
top-right, top-left of the tag seen from its front), in the C library's pixel convention, which
is +0.5 px from OpenCV's pixel-centre convention; the caller decides how to compare.

`--settings tuned` (default) configures WPILib like phil's detector: min cluster 5 px, critical
angle 10 deg, min white-black difference `--white-black` (30), one thread, refine edges, decode
sharpening `--sharpening` (0.25), `--decimate` and `--max-hamming`; `--no-refine-edges` turns the
library's edge refinement off (it costs small tags some decodes).
`--settings wpilib` keeps WPILib's defaults (min cluster 300 px, critical angle 45 deg, decimate
2) except threads = 1, to show what those defaults drop.

`--pose` also runs WPILib's single-tag pose (`AprilTagPoseEstimator.estimateOrthogonalIteration`,
50 iterations) on each detection and times it with the detection (`detect_ms` then covers both),
the closest WPILib analogue of phil's detection + pose step. `--repeat N` times each frame N
times and reports the fastest, as a benchmark does.
"""

import argparse
import json
import math
import os
import statistics
import sys
import time
from importlib.metadata import version

import robotpy_apriltag as at


def read_pgm(path):
    """A binary 8-bit PGM as (width, height, bytes); no numpy needed."""
    with open(path, "rb") as f:
        data = f.read()
    fields = []
    i = 0
    while len(fields) < 4:
        while data[i : i + 1].isspace():
            i += 1
        if data[i : i + 1] == b"#":
            while data[i : i + 1] not in (b"\n", b""):
                i += 1
            continue
        j = i
        while not data[j : j + 1].isspace():
            j += 1
        fields.append(data[i:j])
        i = j
    i += 1  # the single whitespace byte after maxval
    magic, w, h, maxval = fields[0], int(fields[1]), int(fields[2]), int(fields[3])
    if magic != b"P5" or maxval != 255:
        raise ValueError(f"{path}: not an 8-bit binary PGM")
    pixels = data[i : i + w * h]
    if len(pixels) != w * h:
        raise ValueError(f"{path}: truncated")
    return w, h, pixels


def make_detector(args):
    d = at.AprilTagDetector()
    if not d.addFamily("tag36h11", args.max_hamming):
        raise SystemExit("cannot add tag36h11")
    c = d.getConfig()
    c.numThreads = 1
    q = d.getQuadThresholdParameters()
    if args.settings == "tuned":
        c.quadDecimate = args.decimate
        c.quadSigma = 0.0
        c.refineEdges = not args.no_refine_edges
        c.decodeSharpening = args.sharpening
        q.minClusterPixels = 5
        q.criticalAngle = math.radians(10.0)
        q.maxLineFitMSE = 10.0
        q.minWhiteBlackDiff = args.white_black
        q.maxNumMaxima = 10
        q.deglitch = False
    d.setConfig(c)
    d.setQuadThresholdParameters(q)
    return d


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("frames")
    ap.add_argument("--settings", choices=["tuned", "wpilib"], default="tuned")
    ap.add_argument("--decimate", type=float, default=1.0)
    ap.add_argument("--max-hamming", type=int, default=1)
    ap.add_argument("--white-black", type=int, default=30, help="minWhiteBlackDiff when tuned")
    ap.add_argument("--sharpening", type=float, default=0.25, help="decodeSharpening when tuned")
    ap.add_argument("--no-refine-edges", action="store_true")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--pose", action="store_true")
    ap.add_argument("--fx", type=float)
    ap.add_argument("--fy", type=float)
    ap.add_argument("--cx", type=float)
    ap.add_argument("--cy", type=float)
    ap.add_argument("--tag-size", type=float, default=0.1651)
    args = ap.parse_args()

    detector = make_detector(args)
    estimator = None
    if args.pose:
        if None in (args.fx, args.fy, args.cx, args.cy):
            raise SystemExit("--pose needs --fx --fy --cx --cy")
        estimator = at.AprilTagPoseEstimator(
            at.AprilTagPoseEstimator.Config(args.tag_size, args.fx, args.fy, args.cx, args.cy)
        )

    files = sorted(f for f in os.listdir(args.frames) if f.lower().endswith(".pgm"))
    if not files:
        raise SystemExit(f"no .pgm files in {args.frames}")
    times = []
    for name in files:
        w, h, pixels = read_pgm(os.path.join(args.frames, name))
        image = memoryview(pixels).cast("B", (h, w))
        best = math.inf
        dets = []
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            dets = detector.detect(image)
            if estimator is not None:
                for d in dets:
                    estimator.estimateOrthogonalIteration(d, 50)
            best = min(best, time.perf_counter() - t0)
        times.append(best * 1e3)
        out = []
        for d in dets:
            corners = []
            for i in range(4):
                p = d.getCorner(i)
                corners.append([p.x, p.y])
            out.append(
                {
                    "id": d.getId(),
                    "hamming": d.getHamming(),
                    "margin": d.getDecisionMargin(),
                    "corners": corners,
                }
            )
        print(json.dumps({"file": name, "detections": out, "detect_ms": round(best * 1e3, 4)}))
    print(
        json.dumps(
            {
                "summary": {
                    "frames": len(files),
                    "settings": args.settings,
                    "decimate": args.decimate,
                    "pose": bool(args.pose),
                    "mean_ms": round(statistics.fmean(times), 4),
                    "median_ms": round(statistics.median(times), 4),
                    "robotpy_apriltag": version("robotpy-apriltag"),
                }
            }
        )
    )


if __name__ == "__main__":
    sys.exit(main())
