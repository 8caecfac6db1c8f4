#!/usr/bin/env python3
"""OpenCV reference numbers for pinhole's geometry module (reference only, never a dependency).

1. Calibrates OpenCV's left*.jpg samples with calibrateCamera (CALIB_FIX_ASPECT_RATIO, as the
   published left_intrinsics.yml) and times detection and calibration.
2. Measures undistortPoints (OpenCV's default 5 fixed-point iterations, and undistortPointsIter
   with a tight criterion) on every pixel centre of the image: round-trip error after re-distorting
   with projectPoints, and speed. `cargo bench --bench geometry` times pinhole on the same points.

Usage: python3 tools/geometry_reference.py [IMAGE_DIR]   (default recordings/calib)
"""
import glob
import os
import sys
import time

import cv2
import numpy as np

BOARD = (9, 6)
SQUARE = 0.025

# Must match benches/geometry.rs and tests/geometry.rs.
MODELS = {
    "opencv_left plumb_bob": (
        np.array([[535.915733961632, 0, 342.2831547330837],
                  [0, 535.915733961632, 235.5708290978817], [0, 0, 1]]),
        np.array([-0.2663726090966068, -0.03858889892230465, 0.001783194704285296,
                  -0.0002812210044111547, 0.2383915308087849]),
        (640, 480),
    ),
    "strong rational": (
        np.array([[560.0, 0.3, 401.2], [0, 561.5, 297.8], [0, 0, 1]]),
        np.array([2.0, 0.5, 0.0012, -0.0008, 0.01, 2.6, 1.2, 0.1]),
        (800, 600),
    ),
}


def calibrate(image_dir):
    paths = sorted(glob.glob(os.path.join(image_dir, "left*.jpg")))
    obj = np.zeros((BOARD[0] * BOARD[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0:BOARD[0], 0:BOARD[1]].T.reshape(-1, 2) * SQUARE
    objs, imgs, size = [], [], None
    t0 = time.perf_counter()
    for p in paths:
        g = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        size = g.shape[::-1]
        ok, c = cv2.findChessboardCorners(g, BOARD)
        if not ok:
            print(f"  {os.path.basename(p)}: not found")
            continue
        c = cv2.cornerSubPix(g, c, (11, 11), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1))
        objs.append(obj)
        imgs.append(c)
    t_detect = time.perf_counter() - t0
    k0 = np.eye(3)
    t0 = time.perf_counter()
    rms, k, d, _, _ = cv2.calibrateCamera(objs, imgs, size, k0, None,
                                          flags=cv2.CALIB_FIX_ASPECT_RATIO)
    t_cal = time.perf_counter() - t0
    print(f"OpenCV {cv2.__version__}: {len(imgs)}/{len(paths)} boards, detect {t_detect:.3f} s, "
          f"calibrateCamera {t_cal:.3f} s")
    print(f"  rms {rms:.4f}  fx {k[0,0]:.3f} fy {k[1,1]:.3f} cx {k[0,2]:.3f} cy {k[1,2]:.3f}")
    print(f"  dist {np.array2string(d.ravel(), precision=5)}")


def undistort(name, k, d, size):
    w, h = size
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    px = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    n = px.shape[0]
    for label, fn in [
        ("undistortPoints (default)", lambda: cv2.undistortPoints(px, k, d)),
        ("undistortPoints (100 it, 1e-12)", lambda: cv2.undistortPoints(
            px, k, d, None, None, None,
            (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))),
    ]:
        fn()
        t0 = time.perf_counter()
        reps = 3
        for _ in range(reps):
            und = fn()
        dt = (time.perf_counter() - t0) / reps
        pts3 = np.concatenate([und.reshape(-1, 2), np.ones((n, 1))], axis=1)
        back, _ = cv2.projectPoints(pts3, np.zeros(3), np.zeros(3), k, d)
        err = np.linalg.norm(back.reshape(-1, 2) - px.reshape(-1, 2), axis=1)
        print(f"  {name:24s} {label:36s} max {err.max():.3e} px  mean {err.mean():.3e} px  "
              f"{dt * 1e9 / n:.1f} ns/point ({n} points)")


def main():
    image_dir = sys.argv[1] if len(sys.argv) > 1 else "recordings/calib"
    cv2.setNumThreads(1)
    calibrate(image_dir)
    print("undistort every pixel centre, round trip through projectPoints:")
    for name, (k, d, size) in MODELS.items():
        undistort(name, k, d, size)


if __name__ == "__main__":
    main()
