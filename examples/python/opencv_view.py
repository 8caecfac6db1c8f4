#!/usr/bin/env python3
"""A headless OpenCV consumer: per frame, the sharpness (variance of the Laplacian) and the
brightest spot, computed straight on the shared frame, and every 30th frame saved as PNG.

    python3 examples/python/opencv_view.py CAMERA [COUNT] [OUTDIR]

Needs `pip install opencv-python-headless`. OpenCV takes `frame.image` as it is (a read-only
numpy view: functions that only read it need no copy; cv2 writes its results into new arrays).
"""

import sys
from pathlib import Path

import cv2

import pinhole


def main():
    if not 2 <= len(sys.argv) <= 4:
        sys.exit(__doc__.strip().splitlines()[3].strip())
    camera = sys.argv[1]
    count = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    outdir = Path(sys.argv[3]) if len(sys.argv) > 3 else None
    if outdir:
        outdir.mkdir(parents=True, exist_ok=True)
    try:
        sub = pinhole.Subscriber(camera)
    except pinhole.Error as e:
        sys.exit(f"opencv_view.py: {e}")
    for i in range(count):
        frame = sub.next(timeout=5.0)
        if frame is None:
            print("no frame for 5 s", flush=True)
            continue
        with frame:
            gray = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
            sharpness = cv2.Laplacian(gray, cv2.CV_64F).var()
            _, peak, _, (x, y) = cv2.minMaxLoc(cv2.GaussianBlur(gray, (9, 9), 0))
            print(f"seq {frame.sequence} sharpness {sharpness:.1f} brightest {peak:.0f} "
                  f"at ({x}, {y})", flush=True)
            if outdir and i % 30 == 0:
                bgr = cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)
                cv2.imwrite(str(outdir / f"{frame.sequence}.png"), bgr)


if __name__ == "__main__":
    main()
