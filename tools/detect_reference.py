#!/usr/bin/env python3
"""A straightforward Python + OpenCV implementation of the paper's acute-edge method, the
reference `edgetrace bench detector` measures edgetrace's detector against.

Per frame: grey, 3x3 Gaussian blur, auto-Canny (thresholds (1 -/+ 0.33) x the median grey
value), the left-most edge pixel, the contour through it followed (OpenCV's border following,
every pixel of it), and each contour pixel deprojected through the colour intrinsics with its
depth (pixels without depth dropped).

Usage: detect_reference.py DIR [--iterations N] [--warmup N]
DIR holds color_000.png, depth_000.png and intrinsics.json (as data/realsense-d435-office).
Prints one JSON object: the frame size, the traced and deprojected pixel counts, and the mean
and median time per frame in milliseconds on one thread, wall-clock and the thread's CPU time
(steadier on a busy host).
"""

import argparse
import json
import os
import statistics
import time

import cv2
import numpy as np


def detect(bgr, depth, k, scale, sigma=0.33):
    """The edge's deprojected points (N x 3, metres, camera optical frame)."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    blurred = cv2.GaussianBlur(grey, (3, 3), 0)
    median = np.median(blurred)
    lower = int(max(0, (1.0 - sigma) * median))
    upper = int(min(255, (1.0 + sigma) * median))
    edges = cv2.Canny(blurred, lower, upper)
    vs, us = np.nonzero(edges)
    if us.size == 0:
        return np.empty((0, 3)), 0
    first = np.argmin(us)
    start = (int(us[first]), int(vs[first]))
    contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    contour = next(
        c for c in contours if cv2.pointPolygonTest(c, start, False) >= 0
    ).reshape(-1, 2)
    z = depth[contour[:, 1], contour[:, 0]].astype(np.float64) * scale
    keep = z > 0
    u, v, z = contour[keep, 0], contour[keep, 1], z[keep]
    x = (u - k["ppx"]) / k["fx"] * z
    y = (v - k["ppy"]) / k["fy"] * z
    return np.stack([x, y, z], axis=1), len(contour)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir")
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=20)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    with open(os.path.join(args.dir, "intrinsics.json")) as f:
        meta = json.load(f)
    k = meta["streams"]["color"]
    scale = meta["depth_scale_m_per_unit"]
    bgr = cv2.imread(os.path.join(args.dir, "color_000.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(os.path.join(args.dir, "depth_000.png"), cv2.IMREAD_UNCHANGED)
    for _ in range(args.warmup):
        detect(bgr, depth, k, scale)
    times, cpu = [], []
    for _ in range(args.iterations):
        t0, c0 = time.perf_counter(), time.thread_time()
        points, traced = detect(bgr, depth, k, scale)
        cpu.append((time.thread_time() - c0) * 1e3)
        times.append((time.perf_counter() - t0) * 1e3)
    print(
        json.dumps(
            {
                "width": bgr.shape[1],
                "height": bgr.shape[0],
                "traced_pixels": traced,
                "points": len(points),
                "iterations": args.iterations,
                "mean_ms": statistics.fmean(times),
                "median_ms": statistics.median(times),
                "cpu_mean_ms": statistics.fmean(cpu),
                "cpu_median_ms": statistics.median(cpu),
            }
        )
    )


if __name__ == "__main__":
    main()
