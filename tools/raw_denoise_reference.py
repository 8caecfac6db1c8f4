#!/usr/bin/env python3
"""Denoising in the realistic case: synth RAW with Poisson-Gaussian sensor noise at several gains,
through the whole chain, scored against the noise-free render (reference only, never a dependency).

For each conversion gain (DN per electron: shot noise grows with it) `pinhole synth` renders one
1280x720 RGGB 12-bit frame and its noise-free `ideal_000.png`. The frame is developed by
`pinhole develop` (no undistortion, so the geometry is the ideal's) with the denoiser off and with
`--denoise auto` (strength from the sensor data), and with fixed strengths (the best one is
reported, an upper bound like the bilateral's). The OpenCV chain is the same development with
cv2.bilateralFilter bolted on afterwards, the way users do it, with d=5 and sigmaSpace=5 as in
../shared/bench/opencv_isp.py; its sigmaColor is swept and the best value per gain is reported
(tuned on the answer, so it is an upper bound for bilateral). PSNR is over the full RGB image.

Usage: pip install opencv-python-headless numpy
       python3 tools/raw_denoise_reference.py [--pinhole target/release/pinhole] [--gains 1,4,8,16]
"""
import argparse
import os
import subprocess
import tempfile

import cv2
import numpy as np


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def run(cmd):
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pinhole", default="target/release/pinhole")
    ap.add_argument("--gains", default="1,4,8,16")
    a = ap.parse_args()
    print(f"{'gain':>5} {'noisy':>8} {'auto':>8} {'pinhole best':>13} {'(sigma)':>8} "
          f"{'bilateral best':>15} {'(sigmaColor)':>13}")
    with tempfile.TemporaryDirectory() as tmp:
        for g in [float(x) for x in a.gains.split(",")]:
            rec = os.path.join(tmp, f"g{g}")
            run([a.pinhole, "synth", "--out", rec, "--frames", "1", "--gain", str(g)])
            dng = os.path.join(rec, "frame_000.dng")
            ideal = cv2.imread(os.path.join(rec, "ideal_000.png"))
            out = {}
            for mode in ["off", "auto", "5", "10", "20", "40"]:
                png = os.path.join(tmp, f"{mode}.png")
                run([a.pinhole, "develop", dng, "-o", png, "--denoise", mode, "--no-undistort"])
                out[mode] = cv2.imread(png)
            best = max(
                (psnr(cv2.bilateralFilter(out["off"], 5, sc, 5), ideal), sc)
                for sc in [5, 10, 20, 40, 80, 120, 160, 240]
            )
            ours = max((psnr(out[m], ideal), m) for m in ["5", "10", "20", "40"])
            print(f"{g:5.0f} {psnr(out['off'], ideal):8.2f} {psnr(out['auto'], ideal):8.2f} "
                  f"{ours[0]:13.2f} {ours[1]:>8} {best[0]:15.2f} {best[1]:>13}")


if __name__ == "__main__":
    main()
