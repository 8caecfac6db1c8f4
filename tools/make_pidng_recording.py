#!/usr/bin/env python3
"""Make recordings/pidng-rggb10: a synth render re-written by PiDNG (the library picamera2
uses), so the decoding path real Raspberry Pi DNGs take (PiDNG's packed 10-bit samples in one
tile) is covered by tests that need no Python.

Usage (from the repository root):  python3 tools/make_pidng_recording.py
Needs: a built `pinhole` (target/debug/pinhole, or set PINHOLE=path), numpy, rawpy, pidng. Deterministic: same command, same bytes.
"""
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib

import numpy as np
import rawpy
from pidng.core import RAW2DNG, DNGTags, Tag
from pidng.defs import CFAPattern, CalibrationIlluminant, DNGVersion, PhotometricInterpretation

OUT = os.path.join("recordings", "pidng-rggb10")
W, H, FRAMES, BITS = 640, 480, 2, 10


def rational(v, den=10000):
    return [[int(round(x * den)), den] for x in v]


def main():
    tmp = tempfile.mkdtemp(prefix="pinhole-pidng-")
    try:
        subprocess.run(
            [os.environ.get("PINHOLE", "target/debug/pinhole"), "synth", "--out", tmp, "--size", f"{W}x{H}",
             "--pattern", "rggb", "--bits", str(BITS), "--frames", str(FRAMES),
             "--scene", "mixed", "--seed", "7", "--camera", "PiDNG synth"],
            check=True)
        with open(os.path.join(tmp, "truth.toml"), "rb") as f:
            truth = tomllib.load(f)
        s = truth["sensor"]
        os.makedirs(OUT, exist_ok=True)
        for i in range(FRAMES):
            name = f"frame_{i:03}.dng"
            with rawpy.imread(os.path.join(tmp, name)) as raw:
                data = raw.raw_image.astype(np.uint16).copy()
            assert data.shape == (H, W), data.shape
            t = DNGTags()
            t.set(Tag.ImageWidth, W)
            t.set(Tag.ImageLength, H)
            t.set(Tag.TileWidth, W)
            t.set(Tag.TileLength, H)
            t.set(Tag.Orientation, 1)
            t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
            t.set(Tag.SamplesPerPixel, 1)
            t.set(Tag.BitsPerSample, BITS)
            t.set(Tag.CFARepeatPatternDim, [2, 2])
            t.set(Tag.CFAPattern, CFAPattern.RGGB)
            t.set(Tag.BlackLevel, s["black_level"])
            t.set(Tag.WhiteLevel, s["white_level"])
            t.set(Tag.ColorMatrix1, rational(s["color_matrix_1"]))
            t.set(Tag.CalibrationIlluminant1, s["illuminant_exif"])
            t.set(Tag.AsShotNeutral, rational(s["as_shot_neutral"]))
            t.set(Tag.Make, "pinhole")
            t.set(Tag.Model, "PiDNG synth")
            t.set(Tag.UniqueCameraModel, "PiDNG synth")
            t.set(Tag.DNGVersion, DNGVersion.V1_4)
            t.set(Tag.DNGBackwardVersion, DNGVersion.V1_2)
            conv = RAW2DNG()
            conv.options(t, path="", compress=False)
            conv.convert(data, filename=os.path.join(OUT, name))
            shutil.copy(os.path.join(tmp, f"ideal_{i:03}.png"), OUT)
        for f in ("camera_info.yaml", "truth.toml", "recording.toml"):
            shutil.copy(os.path.join(tmp, f), OUT)
    finally:
        shutil.rmtree(tmp)
    print("wrote", OUT)


if __name__ == "__main__":
    sys.exit(main())
