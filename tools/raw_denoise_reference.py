#!/usr/bin/env python3
"""Denoising in the realistic case: synth RAW with Poisson-Gaussian sensor noise at several gains,
through the whole chain (reference only, never a dependency).

For each conversion gain (DN per electron: shot noise grows with it) `pinhole synth` renders one
RGGB 12-bit frame and its noise-free `ideal_000.png`; one more render with a negligible gain and
no read noise gives the chain's own noise-free output. Each noisy frame is developed by `pinhole
develop` (no undistortion) with the denoiser off, with `--denoise auto` (strength from the sensor
data; the sigma it chose is printed) and with fixed strengths (the best is reported, an upper
bound). The OpenCV chain is the same development with cv2.bilateralFilter bolted on afterwards,
d=5 and sigmaSpace=5 as in ../shared/bench/opencv_isp.py, sigmaColor swept and the best kept
(tuned on the answer: an upper bound for bilateral). PSNR over the full RGB image, against
 - `chain`: the same chain's output of the noise-free frame: the noise the denoiser can remove;
 - `ideal`: the noise-free render, which also counts demosaic and sampling error (at low gain
   that error dominates, and blurring it away scores too).
The denoiser keeps chroma at half resolution, which also removes the demosaic's false colour
along the chessboard's edges: that moves the chain's output towards `ideal` and away from
`chain`. The tool prints what the chroma resampling alone does to the noise-free chain output,
the ceiling of the `chain` column.

Usage: pip install opencv-python-headless numpy
       python3 tools/raw_denoise_reference.py [--pinhole target/release/pinhole] [--gains 1,4,16]
           [--work DIR]   (keeps the renders there and reuses them; rendering is the slow part)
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


def develop(pinhole, dng, png, mode):
    r = subprocess.run([pinhole, "develop", dng, "-o", png, "--denoise", mode, "--no-undistort"],
                       check=True, capture_output=True, text=True)
    sigma = [l.split("sigma ")[1].split()[0] for l in r.stderr.splitlines() if "auto: sigma" in l]
    return cv2.imread(png), (sigma[0] if sigma else "")


def half_chroma(img):
    """The denoiser's chroma resampling alone: opponent chroma to 2x2 means and back up
    bilinearly (half pixel i centred between pixels 2i and 2i + 1), luma untouched."""
    x = img.astype(np.float64)
    b, g, r = x[..., 0], x[..., 1], x[..., 2]
    y, u, v = (r + g + b) / np.sqrt(3), (r - b) / np.sqrt(2), (r - 2 * g + b) / np.sqrt(6)
    h, w = u.shape

    def resample(c):
        p = np.pad(c, ((0, h % 2), (0, w % 2)), mode="edge")
        m = p.reshape(p.shape[0] // 2, 2, p.shape[1] // 2, 2).mean(axis=(1, 3))
        return cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR)[:h, :w]

    u, v = resample(u), resample(v)
    out = np.stack([y / np.sqrt(3) - u / np.sqrt(2) + v / np.sqrt(6),
                    y / np.sqrt(3) - 2 * v / np.sqrt(6),
                    y / np.sqrt(3) + u / np.sqrt(2) + v / np.sqrt(6)], axis=-1)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def render(pinhole, out, gain, read_noise):
    if not os.path.exists(os.path.join(out, "frame_000.dng")):
        run([pinhole, "synth", "--out", out, "--frames", "1", "--gain", str(gain),
             "--read-noise", str(read_noise), "--size", "960x540", "--supersample", "2"])
    return os.path.join(out, "frame_000.dng")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pinhole", default="target/release/pinhole")
    ap.add_argument("--gains", default="1,4,16")
    ap.add_argument("--work", default=None)
    a = ap.parse_args()
    tmp_holder = None
    work = a.work
    if work is None:
        tmp_holder = tempfile.TemporaryDirectory()
        work = tmp_holder.name
    os.makedirs(work, exist_ok=True)
    clean_dng = render(a.pinhole, os.path.join(work, "clean"), 0.001, 0)
    ideal = cv2.imread(os.path.join(work, "clean", "ideal_000.png"))
    chain, _ = develop(a.pinhole, clean_dng, os.path.join(work, "clean.png"), "off")
    print(f"noise-free chain output against the ideal render: {psnr(chain, ideal):.2f} dB")
    resampled = half_chroma(chain)
    print(f"the same with its chroma at half resolution and back: {psnr(resampled, ideal):.2f} dB "
          f"against the ideal render, {psnr(resampled, chain):.2f} dB against itself (the "
          f"ceiling of the chain column)")
    fixed = ["4", "6", "9", "12", "16", "20", "24", "28", "32"]
    print(f"{'gain':>5} {'ref':>6} {'noisy':>7} {'auto':>7} {'(sigma)':>8} {'best fixed':>11} "
          f"{'(sigma)':>8} {'bilateral best':>15} {'(sigmaColor)':>13}")
    for g in [float(x) for x in a.gains.split(",")]:
        dng = render(a.pinhole, os.path.join(work, f"g{g}"), g, 2)
        out = {}
        for mode in ["off", "auto"] + fixed:
            out[mode] = develop(a.pinhole, dng, os.path.join(work, f"{mode}.png"), mode)
        for name, ref in [("chain", chain), ("ideal", ideal)]:
            ours = max((psnr(out[m][0], ref), m) for m in fixed)
            bil = max(
                (psnr(cv2.bilateralFilter(out["off"][0], 5, sc, 5), ref), sc)
                for sc in [5, 10, 20, 40, 80, 120, 160, 240]
            )
            print(f"{g:5.0f} {name:>6} {psnr(out['off'][0], ref):7.2f} "
                  f"{psnr(out['auto'][0], ref):7.2f} {out['auto'][1]:>8} {ours[0]:11.2f} "
                  f"{ours[1]:>8} {bil[0]:15.2f} {bil[1]:>13}", flush=True)


if __name__ == "__main__":
    main()
