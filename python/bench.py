#!/usr/bin/env python3
"""Per-frame cost of the Python package against the Rust subscriber, on the same daemon.

    python3 python/bench.py [--count N] [--rate FPS] [--recording DIR] [--camera CAM]

Without --camera it starts its own daemon (target/debug/pinhole, or $PINHOLE_BIN) on the
1080p recording with a private PINHOLE_IPC_ROOT. Then, on that daemon, first the Rust reader
(target/debug/examples/receive_timing, or $PINHOLE_RECEIVE_TIMING) and then this process
take N frames each way:

- call: a frame is already queued (`has_frame()`), and only `try_next()` + `frame.image`
  (Rust: `try_next_frame()` + `pixels()`) is timed: the per-frame overhead of receiving;
- publish_to_array: blocking `next()`, from the daemon's publish timestamp to the array in
  hand (CLOCK_MONOTONIC in both processes): wake-up included.

Prints medians and 90th percentiles in microseconds, and the Python minus Rust medians, and for
scale what `frame.image.copy()` costs. For a
Rust side built like the wheel (release):
    cargo build --release --example receive_timing --no-default-features --features subscriber
    PINHOLE_RECEIVE_TIMING=target/release/examples/receive_timing python3 python/bench.py
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pinhole

REPO = Path(__file__).resolve().parents[1]


def quantile(values, q):
    values = sorted(values)
    return values[round((len(values) - 1) * q)]


def python_side(camera, count):
    with pinhole.Subscriber(camera) as sub:
        while (f := sub.try_next()) is not None:  # the history: old frames
            f.release()
        call = []
        while len(call) < count:
            while not sub.has_frame():
                time.sleep(0.0002)
            t0 = time.perf_counter_ns()
            frame = sub.try_next()
            img = frame.image
            t1 = time.perf_counter_ns()
            call.append((t1 - t0) / 1e3)
            del img
            frame.release()
        latency = []
        while len(latency) < count:
            frame = sub.next(timeout=10.0)
            if frame is None:
                sys.exit("bench.py: no frame for 10 s")
            img = frame.image
            now = time.monotonic_ns()
            latency.append((now - frame.publish_ns) / 1e3)
            del img
            frame.release()
        copy = []  # for scale: what a copy of each frame would cost on top
        while len(copy) < min(count, 50):
            frame = sub.next(timeout=10.0)
            if frame is None:
                sys.exit("bench.py: no frame for 10 s")
            img = frame.image
            t0 = time.perf_counter_ns()
            owned = img.copy()
            copy.append((time.perf_counter_ns() - t0) / 1e3)
            del img, owned
            frame.release()
    return {"call": call, "publish_to_array": latency, "copy": copy}


def rust_side(camera, count):
    exe = Path(
        os.environ.get("PINHOLE_RECEIVE_TIMING")
        or REPO / "target" / "debug" / "examples" / "receive_timing"
    )
    if not exe.is_file():
        sys.exit(f"bench.py: {exe} missing: cargo build --example receive_timing")
    out = subprocess.run(
        [str(exe), camera, str(count)], capture_output=True, text=True, timeout=600
    )
    if out.returncode != 0:
        sys.exit(f"bench.py: receive_timing failed: {out.stderr.strip()}")
    result = {}
    for line in out.stdout.splitlines():
        name, median, p90, n = line.split()
        result["publish_to_array" if name == "publish_to_pixels" else name] = (
            float(median),
            float(p90),
            int(n),
        )
    return result


def start_daemon(recording, rate, work):
    binary = Path(os.environ.get("PINHOLE_BIN") or REPO / "target" / "debug" / "pinhole")
    if not binary.is_file():
        sys.exit(f"bench.py: {binary} missing: cargo build --bin pinhole")
    root = work / "ipc"
    root.mkdir(mode=0o700)
    os.environ["PINHOLE_IPC_ROOT"] = str(root)
    camera = f"bench{os.getpid()}"
    config = work / "daemon.toml"
    config.write_text(
        f'[source]\npath = "{recording}"\npacing = "fixed"\nrate = {rate}\nloop = true\n\n'
        f'[publish]\nenabled = true\ncamera = "{camera}"\n'
    )
    log = open(work / "daemon.log", "wb")
    proc = subprocess.Popen(
        [str(binary), "run", "--config", str(config)], stdout=log, stderr=subprocess.STDOUT
    )
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            sys.exit(f"bench.py: the daemon exited:\n{(work / 'daemon.log').read_text()}")
        try:
            with pinhole.Subscriber(camera) as sub:
                f = sub.next(timeout=2.0)
                if f is not None:
                    f.release()
                    return proc, camera
        except (pinhole.NoSuchCamera, pinhole.DaemonGone):
            time.sleep(0.2)
    proc.kill()
    sys.exit("bench.py: the daemon published no frame within 180 s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--recording", default=str(REPO / "recordings" / "synth-1080p-bggr10"))
    ap.add_argument("--camera", help="a camera of a running daemon (start none)")
    args = ap.parse_args()
    if args.count < 1:
        sys.exit("bench.py: --count: give at least 1")

    with tempfile.TemporaryDirectory(prefix="pinhole-bench.") as tmp:
        proc = None
        camera = args.camera
        if camera is None:
            proc, camera = start_daemon(Path(args.recording).resolve(), args.rate, Path(tmp))
        try:
            with pinhole.Subscriber(camera) as sub:
                f = sub.next(timeout=10.0)
                size = f"{f.width}x{f.height}" if f else "?"
                if f:
                    f.release()
            rust = rust_side(camera, args.count)
            py = python_side(camera, args.count)
        finally:
            if proc is not None:
                proc.terminate()
                proc.wait()

    print(f"camera {camera}, {size}, {args.count} frames per measurement (microseconds)")
    print(f"{'':18} {'rust median':>12} {'rust p90':>9} {'py median':>10} {'py p90':>8} {'py - rust':>10}")
    for name in ("call", "publish_to_array"):
        r_med, r_p90, _ = rust[name]
        p_med, p_p90 = quantile(py[name], 0.5), quantile(py[name], 0.9)
        print(f"{name:18} {r_med:12.2f} {r_p90:9.2f} {p_med:10.2f} {p_p90:8.2f} {p_med - r_med:10.2f}")
    c = py["copy"]
    print(f"{'image.copy()':18} {'':12} {'':9} {quantile(c, 0.5):10.2f} {quantile(c, 0.9):8.2f}"
          "   (what zero-copy saves)")


if __name__ == "__main__":
    main()
