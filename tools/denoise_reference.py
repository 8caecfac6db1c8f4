#!/usr/bin/env python3
"""Reference only (never a runtime or test dependency): OpenCV's bilateral filter, best-tuned,
on the same protocol as `pinhole::quality::denoise` — Kodak24, additive white Gaussian noise
(seeded), noisy image rounded and clipped to 8 bits, PSNR over the full image, mean of the set.

"Best-tuned" means one (d, sigmaColor, sigmaSpace) per noise level, chosen by grid search for
the best mean PSNR over the set: a function of sigma only, like ours.

    python3 tools/denoise_reference.py ../shared/data/kodak24 [--sigmas 10,25] [--quick]
"""
import argparse
import glob
import itertools
import os

import cv2
import numpy as np


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("kodak")
    ap.add_argument("--sigmas", default="10,25")
    ap.add_argument("--quick", action="store_true", help="coarser grid")
    args = ap.parse_args()
    files = sorted(glob.glob(os.path.join(args.kodak, "kodim*.png")))
    if not files:
        raise SystemExit(f"{args.kodak}: no kodim*.png files")
    images = [cv2.imread(f, cv2.IMREAD_COLOR) for f in files]
    for sigma in [float(s) for s in args.sigmas.split(",")]:
        rng = np.random.default_rng(1234 + int(sigma))
        noisy = [
            np.clip(np.round(im + rng.normal(0, sigma, im.shape)), 0, 255).astype(np.uint8)
            for im in images
        ]
        if args.quick:
            grid = itertools.product([5, 9], [1.5 * sigma, 2.5 * sigma, 4 * sigma], [2, 4])
        else:
            grid = itertools.product(
                [5, 7, 9, 11],
                [k * sigma for k in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)],
                [1.5, 2, 3, 4, 6],
            )
        best = None
        for d, sc, ss in grid:
            p = np.mean([psnr(c, cv2.bilateralFilter(n, d, sc, ss)) for c, n in zip(images, noisy)])
            if best is None or p > best[0]:
                best = (p, d, sc, ss)
        noisy_p = np.mean([psnr(c, n) for c, n in zip(images, noisy)])
        print(
            f"sigma {sigma:g}: noisy {noisy_p:.2f} dB, bilateral best {best[0]:.2f} dB "
            f"(d={best[1]}, sigmaColor={best[2]:g}, sigmaSpace={best[3]:g}) on {len(files)} images"
        )


if __name__ == "__main__":
    main()
