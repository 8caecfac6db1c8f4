#!/usr/bin/env python3
"""Checks a daemon's H.264 stream with an independent decoder (FFmpeg, through PyPI `av`).

Starts `pinhole run` on the bundled 720p recording with output.encode = "h264" and a private
PINHOLE_IPC_ROOT, receives the raw frames with examples/dump_frames (the reference reader) and
the stream with examples/h264_subscriber at the same time, stops the daemon, then checks:

- the first access unit is an IDR with SPS and PPS in front of it;
- every access unit decodes to exactly one picture (no B-frames: decode order = output order),
  with the stream's size;
- IDRs come every --interval units after the first (the reader never falls behind at 10 fps);
- every unit's sequence and capture timestamp equal the raw frame's of that sequence;
- each picture, converted back with BT.601 limited range, has a PSNR against the raw RGB frame
  of the same sequence of at least --min-psnr dB (the minimum and mean are printed);
- with --mcap, `pinhole record --mcap --stream h264` of the same stream passes
  tools/mcap/check.py (CompressedVideo, starts at an IDR, every unit decodes).

Usage: check.py --pinhole BIN --dump-frames BIN --h264-reader BIN [--count N] [--interval N]
"""

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import av
import numpy as np

REPO = Path(__file__).resolve().parents[2]
RECORDING = REPO / "recordings" / "synth-720p-rggb12"


def nal_types(data):
    """NAL unit types of an Annex B byte stream, in order."""
    out, i = [], 0
    while True:
        i = data.find(b"\x00\x00\x01", i)
        if i < 0 or i + 3 >= len(data):
            return out
        out.append(data[i + 3] & 0x1F)
        i += 3


def yuv420_to_rgb(frame):
    """BT.601 limited range to RGB8, computed here rather than by swscale, so the check does not
    depend on the decoder's colour defaults."""
    y = frame.to_ndarray(format="yuv420p")
    h, w = frame.height, frame.width
    luma = y[:h].astype(np.float64)
    cb = y[h : h + h // 4].reshape(h // 2, w // 2).astype(np.float64)
    cr = y[h + h // 4 :].reshape(h // 2, w // 2).astype(np.float64)
    cb = cb.repeat(2, axis=0).repeat(2, axis=1) - 128.0
    cr = cr.repeat(2, axis=0).repeat(2, axis=1) - 128.0
    yy = (luma - 16.0) * 255.0 / 219.0
    k = 255.0 / 224.0
    r = yy + k * 1.402 * cr
    g = yy - k * (0.114 * 1.772 / 0.587) * cb - k * (0.299 * 1.402 / 0.587) * cr
    b = yy + k * 1.772 * cb
    return np.clip(np.stack([r, g, b], axis=-1).round(), 0, 255).astype(np.uint8)


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def start_until(cmd, env, ready, deadline, log):
    """Starts `cmd` again until `ready(proc)` (it failed to connect: the daemon is not up yet)."""
    while True:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=log, text=True)
        if ready(proc):
            return proc
        proc.wait()
        if time.monotonic() > deadline:
            sys.exit(f"{cmd[0]} never connected (see {log.name})")
        time.sleep(0.3)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pinhole", required=True)
    ap.add_argument("--dump-frames", required=True)
    ap.add_argument("--h264-reader", required=True)
    ap.add_argument("--count", type=int, default=45)
    ap.add_argument("--interval", type=int, default=10)
    ap.add_argument("--min-psnr", type=float, default=32.0)
    ap.add_argument("--keep", help="keep the work files in this directory")
    ap.add_argument(
        "--mcap",
        action="store_true",
        help="also record the stream with `pinhole record --mcap --stream h264` and check the "
        "file with tools/mcap/check.py (needs PyPI mcap, mcap-protobuf-support)",
    )
    args = ap.parse_args()

    work = Path(args.keep or tempfile.mkdtemp(prefix="pinhole-h264-"))
    work.mkdir(parents=True, exist_ok=True)
    ipc = Path(tempfile.mkdtemp(prefix="pinhole-h264-ipc-"))
    os.chmod(ipc, 0o700)
    env = dict(os.environ, PINHOLE_IPC_ROOT=str(ipc))
    camera = f"h264check{os.getpid()}"
    cfg = work / "daemon.toml"
    cfg.write_text(
        f"""[source]
path = "{RECORDING}"
pacing = "fixed"
rate = 10.0
loop = true

[output]
encode = "h264"
keyframe_interval = {args.interval}
bitrate_kbps = 8000

[publish]
enabled = true
camera = "{camera}"
"""
    )
    log = open(work / "log.txt", "w")
    daemon = subprocess.Popen(
        [args.pinhole, "run", "--config", str(cfg)], env=env, stdout=log, stderr=log
    )
    raw_lines = []
    try:
        deadline = time.monotonic() + 90
        raw_dir, h264_dir = work / "raw", work / "h264"

        def first_frame(proc):
            line = proc.stdout.readline()
            if line.startswith("FRAME "):
                raw_lines.append(line)
                return True
            return False

        dump = start_until(
            [args.dump_frames, camera, str(args.count + 200), str(raw_dir)],
            env,
            first_frame,
            deadline,
            log,
        )
        try:
            # The encoder makes its stream once it has subscribed to the frames: until then
            # the reader is told there is no h264 stream, and tries again.
            while True:
                reader = subprocess.run(
                    [args.h264_reader, camera, str(args.count), str(h264_dir)],
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=120,
                )
                log.write(reader.stdout + reader.stderr)
                if reader.returncode == 0:
                    break
                if "no h264 stream" not in reader.stderr or time.monotonic() > deadline:
                    sys.exit(f"h264_subscriber failed: {reader.stderr.strip()}")
                time.sleep(0.3)
            if args.mcap:
                # The stream into an MCAP file as foxglove.CompressedVideo, while dump_frames
                # still runs, so tools/mcap/check.py has the raw frames to decode against.
                mcap_file = work / "h264.mcap"
                rec = subprocess.run(
                    [args.pinhole, "record", "--mcap", str(mcap_file), "--camera", camera,
                     "--stream", "h264", "--frames", "12"],
                    env=env, capture_output=True, text=True, timeout=120,
                )
                log.write(rec.stdout + rec.stderr)
                if rec.returncode != 0:
                    sys.exit(f"record --mcap --stream h264 failed: {rec.stderr.strip()}")
        finally:
            dump.send_signal(signal.SIGTERM)
            out, _ = dump.communicate(timeout=30)
            raw_lines.extend(out.splitlines())
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=30)
        except subprocess.TimeoutExpired:
            daemon.kill()
        log.close()
        shutil.rmtree(ipc, ignore_errors=True)

    raw_ts = {}
    for line in raw_lines:
        parts = line.split()
        if len(parts) == 3 and parts[0] == "FRAME":
            raw_ts[int(parts[1])] = int(parts[2])
    stream = (h264_dir / f"{camera}.h264").read_bytes()
    index = []
    for line in (h264_dir / f"{camera}.index").read_text().splitlines():
        seq, ts, off, length, idr = map(int, line.split())
        index.append((seq, ts, off, length, idr))
    assert len(index) == args.count, f"{len(index)} access units, wanted {args.count}"
    units = [stream[off : off + length] for _, _, off, length, _ in index]
    assert sum(len(u) for u in units) == len(stream)

    first = nal_types(units[0])
    assert first[:3] == [7, 8, 5], f"first access unit's NAL types: {first}"
    idrs = [i for i, u in enumerate(units) if 5 in nal_types(u)]
    for i in idrs:
        t = nal_types(units[i])
        assert 7 in t and 8 in t, f"IDR at unit {i} without SPS/PPS: {t}"
    assert [i for i, row in enumerate(index) if row[4]] == idrs, "index's IDR column"
    want = list(range(0, len(units), args.interval))
    assert idrs == want, f"IDRs at {idrs}, wanted every {args.interval}: {want}"
    for u in units:
        assert all(t in (1, 5, 6, 7, 8, 9) for t in nal_types(u)), nal_types(u)

    codec = av.CodecContext.create("h264", "r")
    pictures = []
    for i, u in enumerate(units):
        got = codec.decode(av.Packet(u))
        pictures.extend(got)
    pictures.extend(codec.decode(None))
    assert len(pictures) == len(units), f"{len(pictures)} pictures from {len(units)} units"

    values, matched = [], 0
    for (seq, ts, _, _, _), pic in zip(index, pictures):
        assert (pic.width, pic.height) == (1280, 720), (pic.width, pic.height)
        if seq not in raw_ts:
            continue
        matched += 1
        assert raw_ts[seq] == ts, f"sequence {seq}: timestamp {ts}, raw frame's {raw_ts[seq]}"
        raw = np.fromfile(raw_dir / f"{seq}.rgb", dtype=np.uint8).reshape(720, 1280, 3)
        values.append(psnr(yuv420_to_rgb(pic), raw))
    # dump_frames saves every frame at 10 fps; a few may be missed on a loaded machine.
    assert matched >= len(units) * 3 // 4, f"only {matched} of {len(units)} units had a raw frame"
    seqs = [row[0] for row in index]
    assert seqs == sorted(set(seqs)), "sequences rise"
    print(
        f"h264: {len(units)} units, IDRs at {idrs}, {len(stream)} bytes; "
        f"PSNR vs raw over {matched} frames: min {min(values):.2f} dB, "
        f"mean {np.mean(values):.2f} dB"
    )
    assert min(values) >= args.min_psnr, f"PSNR {min(values):.2f} dB < {args.min_psnr}"
    if args.mcap:
        check = subprocess.run(
            [sys.executable, str(REPO / "tools/mcap/check.py"), str(work / "h264.mcap"),
             "--camera", camera, "--kind", "h264", "--count", "12", "--raw-dir", str(raw_dir),
             "--min-psnr", str(args.min_psnr)],
            capture_output=True, text=True,
        )
        print(check.stdout.strip(), check.stderr.strip())
        assert check.returncode == 0, "the H.264 MCAP file failed its check"
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
