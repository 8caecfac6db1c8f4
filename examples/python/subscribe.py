#!/usr/bin/env python3
"""Prints the camera model and a line per frame of a pinhole camera.

    python3 examples/python/subscribe.py CAMERA [COUNT]

Keeps reading across a daemon restart (reconnect=True is the default): while the daemon is
gone it prints "waiting", and the first frame of the new daemon says "daemon back".
"""

import sys
import time

import pinhole


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__.strip().splitlines()[2].strip())
    camera = sys.argv[1]
    count = int(sys.argv[2]) if len(sys.argv) == 3 else None
    try:
        sub = pinhole.Subscriber(camera)
    except pinhole.Error as e:  # NoSuchCamera, AccessDenied, ...: the message says what to do
        sys.exit(f"subscribe.py: {e}")
    info = sub.camera_info(timeout=2.0)
    if info is not None:
        fx, fy = info["K"][0, 0], info["K"][1, 1]
        print(f"camera_info {info['width']}x{info['height']} fx={fx:.1f} fy={fy:.1f} "
              f"model={info['distortion_model']} calibration={info['calibration_id']}")
    got = 0
    while count is None or got < count:
        frame = sub.next(timeout=1.0)
        if frame is None:
            print("waiting" if not sub.connected else "no frame for 1 s", flush=True)
            continue
        with frame:
            img = frame.image  # (h, w, 3) uint8, read-only, in the daemon's shared memory
            age_ms = (time.monotonic_ns() - frame.timestamp_ns) / 1e6
            note = " daemon back" if frame.first_after_reconnect else ""
            print(f"seq {frame.sequence} {img.shape[1]}x{img.shape[0]} mean {img.mean():.1f} "
                  f"age {age_ms:.1f} ms gap {frame.gap}{note}", flush=True)
        got += 1
    print(f"FRAMES {got} received {sub.received} dropped {sub.dropped} "
          f"reconnects {sub.reconnects}", flush=True)


if __name__ == "__main__":
    main()
