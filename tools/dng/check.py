#!/usr/bin/env python3
"""Checks that DNG files open in a raw developer other than pinhole.

Usage:
    tools/dng/check.py [--bars N] [--save DIR] FILE.dng [FILE.dng ...]

For every FILE, in order:
  1. `exiftool -validate -warning -a FILE` (Debian: libimage-exiftool-perl) must report
     `Validate: OK` and print no `Warning` line.
  2. LibRaw (PyPI `rawpy`, with `numpy`) must open FILE and develop it: camera white balance
     (AsShotNeutral), LibRaw's default sRGB output and gamma, 8 bits. The developed image must
     have the file's size, three channels (one for a monochrome DNG) and must not be blank.
     LibRaw opens no image under 22 pixels wide or high; such a file fails with that reason.
  3. With `--bars N`: the developed image must show N vertical bars of equal width in the order
     of the 75% colour-bar test pattern of vivid and vimc (white, yellow, cyan, green, magenta,
     red, blue, black; N of at most 8 checks the first N). Each bar is judged by the median
     colour of its middle (half its width, the middle half of the height, so on-screen text and
     bar edges do not count): white is bright and unsaturated, black is dark, every other bar
     must be saturated and its hue within 30 degrees of its colour's (red 0, yellow 60, green
     120, cyan 180, blue 240, magenta 300). Swapped red and blue (a wrong CFA pattern) or a tint
     (a wrong AsShotNeutral) fails.
  With `--save DIR`: each developed image is also written as DIR/<file stem>.ppm.

Output: one line per file, `FILE: ok (...)` or `FILE: FAIL: <why>`, then a summary.
Exit status: 0 when every file passed, 1 when any failed, 2 on a usage error or when exiftool,
rawpy or numpy is missing (the message says what to install).

This interface is stable: other scripts (the vivid/vimc VM test) call it.
"""

import argparse
import colorsys
import os
import shutil
import subprocess
import sys

BARS = [
    # name, expected hue in degrees (None: achromatic)
    ("white", None),
    ("yellow", 60.0),
    ("cyan", 180.0),
    ("green", 120.0),
    ("magenta", 300.0),
    ("red", 0.0),
    ("blue", 240.0),
    ("black", None),
]
HUE_TOLERANCE = 30.0
# A chromatic bar's saturation must be at least this; white's at most WHITE_MAX_SAT.
MIN_SAT = 0.35
WHITE_MAX_SAT = 0.25
# Brightness (HSV value) relative to the brightest bar: white and colours above BRIGHT, black
# below DARK.
BRIGHT = 0.35
DARK = 0.2
# LibRaw refuses raw images narrower or lower than this (its identify step).
LIBRAW_MIN_SIZE = 22


class Failure(Exception):
    pass


def exiftool_check(path):
    """Runs exiftool's validator; returns the image's (width, height) or raises Failure."""
    r = subprocess.run(
        ["exiftool", "-validate", "-warning", "-a", "-s", "-ImageWidth", "-ImageHeight", path],
        capture_output=True,
        text=True,
    )
    lines = [l.strip() for l in r.stdout.splitlines() if l.strip()]
    values = dict(
        (k.strip(), v.strip()) for k, v in (l.split(":", 1) for l in lines if ":" in l)
    )
    warnings = [
        l.split(":", 1)[1].strip() for l in lines if l.split(":", 1)[0].strip() == "Warning"
    ]
    validate = [l.split(":", 1)[1].strip() for l in lines if l.split(":", 1)[0].strip() == "Validate"]
    if r.returncode != 0 or warnings or validate != ["OK"]:
        detail = "; ".join(warnings) or r.stderr.strip() or " ".join(lines) or "no output"
        raise Failure(f"exiftool -validate: {', '.join(validate) or 'no result'}: {detail}")
    try:
        return int(values["ImageWidth"]), int(values["ImageHeight"])
    except (KeyError, ValueError):
        raise Failure("exiftool found no ImageWidth/ImageHeight")


def develop(path, size):
    import numpy as np
    import rawpy

    if min(size) < LIBRAW_MIN_SIZE:
        raise Failure(
            f"the image is {size[0]}x{size[1]}; LibRaw opens no raw image under "
            f"{LIBRAW_MIN_SIZE} pixels wide or high (a LibRaw limit, not a fault of the file)"
        )
    try:
        with rawpy.imread(path) as raw:
            rgb = raw.postprocess(use_camera_wb=True, output_bps=8)
            want = (raw.sizes.height, raw.sizes.width)
            pattern = raw.color_desc.decode(errors="replace")
            wb = list(raw.camera_whitebalance)
    except Exception as e:  # LibRaw's errors are several classes; all mean "cannot develop".
        raise Failure(f"LibRaw (rawpy) cannot open or develop it: {type(e).__name__}: {e}")
    # A monochrome DNG develops to one grey channel.
    if rgb.ndim != 3 or rgb.shape[2] not in (1, 3):
        raise Failure(f"LibRaw developed a {rgb.shape} array, not an RGB or grey image")
    # LibRaw may develop a 2-pixel-smaller image for some CFA layouts; allow a little slack.
    if abs(rgb.shape[0] - want[0]) > 4 or abs(rgb.shape[1] - want[1]) > 4:
        raise Failure(f"developed {rgb.shape[1]}x{rgb.shape[0]}, the file is {want[1]}x{want[0]}")
    if int(np.max(rgb)) == 0:
        raise Failure("the developed image is black everywhere")
    return rgb, f"{pattern} camera WB {[round(v, 3) for v in wb[:3]]}"


def check_bars(rgb, n):
    import numpy as np

    h, w, channels = rgb.shape
    if channels != 3:
        raise Failure("a monochrome image has no colour bars")
    bars = []
    for i in range(n):
        x0, x1 = (i * w) // n, ((i + 1) * w) // n
        q = (x1 - x0) // 4
        region = rgb[h // 4 : h - h // 4, x0 + q : x1 - q].reshape(-1, 3).astype(float) / 255.0
        if region.size == 0:
            raise Failure(f"the image ({w}x{h}) is too small for {n} bars")
        bars.append(np.median(region, axis=0))
    top = max(float(max(c)) for c in bars)
    if top <= 0:
        raise Failure("every bar is black")
    seen, bad = [], []
    for i, (c, (name, hue)) in enumerate(zip(bars, BARS)):
        hh, s, v = colorsys.rgb_to_hsv(*(float(x) for x in c))
        v /= top
        deg = hh * 360.0
        rgb8 = "(" + ",".join(str(int(round(x * 255))) for x in c) + ")"
        seen.append(f"{name}{rgb8}")
        if name == "black":
            ok = v < DARK
            why = f"value {v:.2f} (dark below {DARK})"
        elif hue is None:
            ok = v >= BRIGHT and s <= WHITE_MAX_SAT
            why = f"value {v:.2f}, saturation {s:.2f} (bright, saturation <= {WHITE_MAX_SAT})"
        else:
            off = abs((deg - hue + 180.0) % 360.0 - 180.0)
            ok = v >= BRIGHT and s >= MIN_SAT and off <= HUE_TOLERANCE
            why = (
                f"hue {deg:.0f} (want {hue:.0f}+-{HUE_TOLERANCE:.0f}), saturation {s:.2f}, "
                f"value {v:.2f}"
            )
        if not ok:
            bad.append(f"bar {i + 1} should be {name} but is RGB {rgb8}: {why}")
    if bad:
        raise Failure("; ".join(bad))
    return " ".join(seen)


def save_ppm(rgb, path):
    h, w, channels = rgb.shape
    with open(path, "wb") as f:
        f.write(b"%s\n%d %d\n255\n" % (b"P6" if channels == 3 else b"P5", w, h))
        f.write(rgb.tobytes())


def main(argv):
    ap = argparse.ArgumentParser(
        description="Validate DNGs with exiftool and develop them with LibRaw (rawpy)."
    )
    ap.add_argument("--bars", type=int, metavar="N", help="expect N vertical 75%% colour bars")
    ap.add_argument("--save", metavar="DIR", help="write each developed image as DIR/<stem>.ppm")
    ap.add_argument("files", nargs="+", metavar="FILE")
    a = ap.parse_args(argv)
    if a.bars is not None and not 1 <= a.bars <= len(BARS):
        ap.error(f"--bars must be 1 to {len(BARS)}")
    if shutil.which("exiftool") is None:
        print("check.py: exiftool not found: apt-get install libimage-exiftool-perl", file=sys.stderr)
        return 2
    try:
        import numpy  # noqa: F401
        import rawpy  # noqa: F401
    except ImportError as e:
        print(f"check.py: {e}: python3 -m pip install rawpy numpy", file=sys.stderr)
        return 2
    if a.save:
        os.makedirs(a.save, exist_ok=True)
    failed = 0
    for path in a.files:
        try:
            if not os.path.isfile(path):
                raise Failure("no such file")
            size = exiftool_check(path)
            rgb, info = develop(path, size)
            if a.save:
                stem = os.path.splitext(os.path.basename(path))[0]
                save_ppm(rgb, os.path.join(a.save, stem + ".ppm"))
            msg = f"exiftool OK; LibRaw developed {rgb.shape[1]}x{rgb.shape[0]} {info}"
            if a.bars:
                msg += "; bars " + check_bars(rgb, a.bars)
            print(f"{path}: ok ({msg})")
        except Failure as e:
            failed += 1
            print(f"{path}: FAIL: {e}")
    n = len(a.files)
    if failed:
        print(f"check.py: {failed} of {n} DNGs failed", file=sys.stderr)
        return 1
    print(f"check.py: all {n} DNGs passed")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
