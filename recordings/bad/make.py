#!/usr/bin/env python3
"""Regenerate the bad-input files in this directory (deterministic).

A small valid 8-bit DNG is written with PiDNG and then damaged in one specific way per file;
tests/decode.rs and tests/recording.rs check each is refused with a clear message.
Run from this directory: python3 make.py
"""
import struct

import numpy as np
from pidng.core import RAW2DNG, DNGTags, Tag
from pidng.defs import CFAPattern, DNGVersion, PhotometricInterpretation

W, H = 32, 24


def valid():
    t = DNGTags()
    t.set(Tag.ImageWidth, W)
    t.set(Tag.ImageLength, H)
    t.set(Tag.TileWidth, W)
    t.set(Tag.TileLength, H)
    t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    t.set(Tag.SamplesPerPixel, 1)
    t.set(Tag.BitsPerSample, 8)
    t.set(Tag.CFARepeatPatternDim, [2, 2])
    t.set(Tag.CFAPattern, CFAPattern.RGGB)
    t.set(Tag.WhiteLevel, 255)
    t.set(Tag.UniqueCameraModel, "bad input")
    t.set(Tag.DNGVersion, DNGVersion.V1_4)
    data = (np.arange(W * H, dtype=np.uint16).reshape(H, W) % 251)
    conv = RAW2DNG()
    conv.options(t, path="", compress=False)
    return bytes(conv.convert(data))


def patch(b, tag, value):
    b = bytearray(b)
    (off,) = struct.unpack_from("<I", b, 4)
    (n,) = struct.unpack_from("<H", b, off)
    for i in range(n):
        at = off + 2 + 12 * i
        t, typ, count = struct.unpack_from("<HHI", b, at)
        if t == tag:
            if typ == 3:
                struct.pack_into("<HH", b, at + 8, value, 0)
            else:
                struct.pack_into("<I", b, at + 8, value)
            return bytes(b)
    raise KeyError(tag)


good = valid()
open("truncated.dng", "wb").write(good[: len(good) // 2])
open("not-a-dng.dng", "wb").write(b"This is a text file with a .dng name, not a DNG.\n")
open("zero-width.dng", "wb").write(patch(good, 256, 0))
open("absurd-size.dng", "wb").write(patch(patch(good, 256, 3_000_000), 257, 3_000_000))
b = bytearray(good)
(off,) = struct.unpack_from("<I", b, 4)
struct.pack_into("<H", b, off, 0xFFFF)
open("corrupt-ifd.dng", "wb").write(bytes(b))
open("missing-frame/frame_000.dng", "wb").write(good)
open("missing-frame/recording.toml", "w").write(
    'camera = "bad input"\n\n[[frames]]\nfile = "frame_000.dng"\ntimestamp_ns = 0\n\n'
    '[[frames]]\nfile = "frame_001.dng"\ntimestamp_ns = 33333333\n'
)
