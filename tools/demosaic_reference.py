#!/usr/bin/env python3
"""Reference CPSNR from colour-demosaicing on the Kodak protocol (reference only, not used by
the product or its tests).

Same protocol as pinhole's `quality::demosaic`: mosaic the 8-bit sRGB image to RGGB, values
/ 255, demosaic, x 255, round and clip to 8 bit, CPSNR over R, G, B together with a 10 px
border crop, mean over the images. Prints a table, or JSON with --json.

    pip install colour-demosaicing
    python3 tools/demosaic_reference.py ../shared/data/kodak24 [--json]
"""

import argparse
import json
import pathlib
import sys

import numpy as np

try:
    import cv2
except ImportError:  # pragma: no cover
    cv2 = None

from colour_demosaicing import (
    demosaicing_CFA_Bayer_bilinear,
    demosaicing_CFA_Bayer_Malvar2004,
    demosaicing_CFA_Bayer_Menon2007,
    mosaicing_CFA_Bayer,
)

CROP = 10

METHODS = {
    "bilinear": lambda cfa: demosaicing_CFA_Bayer_bilinear(cfa, "RGGB"),
    "malvar": lambda cfa: demosaicing_CFA_Bayer_Malvar2004(cfa, "RGGB"),
    "menon": lambda cfa: demosaicing_CFA_Bayer_Menon2007(cfa, "RGGB", refining_step=False),
    "menon+refine": lambda cfa: demosaicing_CFA_Bayer_Menon2007(cfa, "RGGB", refining_step=True),
}


def load_rgb(path):
    if cv2 is not None:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        return bgr[:, :, ::-1].copy()
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"))


def cpsnr(a, b, crop=CROP):
    a = a[crop:-crop, crop:-crop].astype(np.float64)
    b = b[crop:-crop, crop:-crop].astype(np.float64)
    mse = np.mean((a - b) ** 2)
    per = [np.mean((a[..., c] - b[..., c]) ** 2) for c in range(3)]
    to_db = lambda m: float("inf") if m == 0 else 10 * np.log10(255.0**2 / m)
    return to_db(mse), [to_db(m) for m in per]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("kodak_dir")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--methods", default="bilinear,malvar,menon")
    args = ap.parse_args()
    paths = sorted(pathlib.Path(args.kodak_dir).glob("kodim*.png"))
    if not paths:
        sys.exit(f"{args.kodak_dir}: no kodim*.png files")
    methods = args.methods.split(",")
    table = {m: [] for m in methods}
    for p in paths:
        rgb = load_rgb(p)
        cfa = mosaicing_CFA_Bayer(rgb.astype(np.float64) / 255.0, "RGGB")
        for m in methods:
            out = METHODS[m](cfa)
            out8 = np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)
            table[m].append((p.stem,) + tuple([cpsnr(rgb, out8)[0]]))
    means = {m: float(np.mean([v for _, v in table[m]])) for m in methods}
    if args.json:
        print(json.dumps({"images": {m: dict(table[m]) for m in methods}, "mean_cpsnr": means}))
        return
    print("colour-demosaicing reference, Kodak protocol (RGGB, 10 px crop)")
    print(f"{'image':<16}" + "".join(f" {m:>12}" for m in methods))
    for i, p in enumerate(paths):
        print(f"{p.stem:<16}" + "".join(f" {table[m][i][1]:>12.2f}" for m in methods))
    print(f"{'mean CPSNR':<16}" + "".join(f" {means[m]:>12.2f}" for m in methods))


if __name__ == "__main__":
    main()
