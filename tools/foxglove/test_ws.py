#!/usr/bin/env python3
"""Checks the daemon's live Foxglove view as a Foxglove client does (tools/foxglove/test.sh
starts the daemon and runs this).

Over the WebSocket protocol (subprotocol foxglove.sdk.v1, PyPI `websockets`):
  1. serverInfo and advertise arrive; the camera has its image (foxglove.CompressedImage),
     calibration (foxglove.CameraCalibration) and status (JSON) channels;
  2. a subscription gets frames: each JPEG decodes (Pillow) to the calibration's size, and its
     PSNR against the nearest raw frame (examples/dump_frames' .rgb files) is high; the
     frame rate to this client is measured; calibration and status arrive and make sense;
  3. after unsubscribing no more images come;
  4. a client that subscribes and then never reads does not grow the daemon's RSS (read from
     /proc/PID/status) beyond a bound, and a reading client meanwhile keeps its frame rate.

Prints `NAME: value` lines for the numbers and `N passed, N failed` at the end.
"""

import argparse
import asyncio
import base64
import io
import json
import os
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np
import websockets
from PIL import Image

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01

results = []


def check(name, ok, detail=""):
    results.append(ok)
    print(f"{'ok' if ok else 'FAIL'}: {name}{' (' + detail + ')' if detail else ''}", flush=True)


# --- the few protobuf wire-format pieces the two schemas need -------------------------------


def varint(buf, i):
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def fields(buf):
    """(field number, wire type, value) of a protobuf message, top level only."""
    i = 0
    while i < len(buf):
        key, i = varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 2:
            n, i = varint(buf, i)
            value, i = buf[i : i + n], i + n
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        yield number, wire, value


def compressed_image(buf):
    out = {}
    for number, _, value in fields(buf):
        if number == 2:
            out["data"] = bytes(value)
        elif number == 3:
            out["format"] = bytes(value).decode()
        elif number == 4:
            out["frame_id"] = bytes(value).decode()
    return out


def doubles(value):
    return list(struct.unpack(f"<{len(value) // 8}d", value))


def camera_calibration(buf):
    out = {"d": [], "k": []}
    for number, wire, value in fields(buf):
        if number == 2:
            out["width"] = struct.unpack("<I", value)[0]
        elif number == 3:
            out["height"] = struct.unpack("<I", value)[0]
        elif number == 4:
            out["distortion_model"] = bytes(value).decode()
        elif number == 5:
            out["d"] += doubles(value) if wire == 2 else [struct.unpack("<d", value)[0]]
        elif number == 6:
            out["k"] += doubles(value) if wire == 2 else [struct.unpack("<d", value)[0]]
        elif number == 9:
            out["frame_id"] = bytes(value).decode()
    return out


# --- helpers --------------------------------------------------------------------------------


def rss_kib(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def load_raw_frames(directory, width, height):
    frames = []
    for f in sorted(Path(directory).glob("*.rgb")):
        data = np.frombuffer(f.read_bytes(), dtype=np.uint8)
        if data.size == width * height * 3:
            frames.append(data.reshape(height, width, 3))
    return frames


async def hello(ws):
    """serverInfo, then the advertised channels by topic."""
    info = json.loads(await asyncio.wait_for(ws.recv(), 10))
    channels = {}
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        msg = await asyncio.wait_for(ws.recv(), 10)
        if isinstance(msg, str):
            j = json.loads(msg)
            if j.get("op") == "advertise":
                for ch in j["channels"]:
                    channels[ch["topic"]] = ch
                if channels:
                    break
    return info, channels


async def receive(ws, seconds, subs):
    """Binary messages for `seconds`: {subscription id: [payload, ...]}."""
    got = {s: [] for s in subs}
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return got
        try:
            msg = await asyncio.wait_for(ws.recv(), left)
        except asyncio.TimeoutError:
            return got
        if isinstance(msg, bytes) and msg and msg[0] == OP_MESSAGE_DATA:
            sub, _log_time = struct.unpack_from("<IQ", msg, 1)
            got.setdefault(sub, []).append(msg[13:])


def stalled_client(host, port, channel_id):
    """A raw socket that does the WebSocket handshake, subscribes, and never reads again."""
    s = socket.create_connection((host, port))
    # A small receive buffer so the server meets a full socket quickly.
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert b" 101 " in head.split(b"\r\n")[0], head
    payload = json.dumps(
        {"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel_id}]}
    ).encode()
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    assert len(payload) < 126
    s.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + masked)
    return s


async def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--camera", required=True)
    ap.add_argument("--pid", type=int, required=True, help="the daemon's pid (RSS)")
    ap.add_argument("--raw-dir", help="dump_frames output of the same camera (PSNR)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--stall-seconds", type=float, default=20.0)
    ap.add_argument("--min-fps", type=float, default=3.0)
    ap.add_argument("--min-psnr", type=float, default=30.0)
    ap.add_argument("--max-rss-growth-mib", type=float, default=48.0)
    args = ap.parse_args()
    cam = args.camera
    topic = {k: f"/pinhole/{cam}/{k}" for k in ("image", "calibration", "status")}

    async with websockets.connect(
        args.url, subprotocols=[SUBPROTOCOL], max_size=64 << 20
    ) as ws:
        check("subprotocol foxglove.sdk.v1 accepted", ws.subprotocol == SUBPROTOCOL)
        info, channels = await hello(ws)
        check("serverInfo arrives", info.get("op") == "serverInfo", info.get("name", ""))
        check(
            "the camera's three channels are advertised",
            all(t in channels for t in topic.values()),
            ", ".join(sorted(channels)),
        )
        if not all(t in channels for t in topic.values()):
            return
        image_ch = channels[topic["image"]]
        check(
            "image is foxglove.CompressedImage (protobuf)",
            image_ch["schemaName"] == "foxglove.CompressedImage"
            and image_ch["encoding"] == "protobuf",
        )
        check(
            "calibration is foxglove.CameraCalibration",
            channels[topic["calibration"]]["schemaName"] == "foxglove.CameraCalibration",
        )
        check("status is JSON", channels[topic["status"]]["encoding"] == "json")

        subs = {1: image_ch["id"], 2: channels[topic["calibration"]]["id"],
                3: channels[topic["status"]]["id"]}
        await ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": s, "channelId": c} for s, c in subs.items()],
        }))
        # The first frame may take a moment (subscription, next frame); the rate is measured
        # from the first image on.
        first = await receive(ws, 3.0, subs)
        t0 = time.monotonic()
        got = await receive(ws, args.seconds, subs)
        elapsed = time.monotonic() - t0
        images = first[1] + got[1]
        fps = len(got[1]) / elapsed
        print(f"WS_FPS: {fps:.2f}", flush=True)
        check(f"images arrive at >= {args.min_fps} fps", fps >= args.min_fps, f"{fps:.2f} fps")
        cals = [camera_calibration(m) for m in first[2] + got[2]]
        statuses = [json.loads(m) for m in first[3] + got[3]]
        check("calibration arrives", bool(cals))
        check("status arrives", bool(statuses))
        if not (images and cals and statuses):
            return
        cal = cals[-1]
        check(
            "calibration has K, size and frame_id",
            len(cal["k"]) == 9 and cal.get("width", 0) > 0 and cal.get("frame_id") == cam,
            f"{cal.get('width')}x{cal.get('height')} {cal.get('distortion_model')}",
        )
        st = statuses[-1]
        check(
            "status says streaming, with fps and drops",
            st.get("state") == "streaming" and "fps" in st and "frames_dropped" in st,
            json.dumps(st),
        )
        img = compressed_image(images[-1])
        check("image format is jpeg, frame_id the camera", img.get("format") == "jpeg"
              and img.get("frame_id") == cam)
        pic = Image.open(io.BytesIO(img["data"]))
        pic.load()
        check(
            "the JPEG decodes to the calibration's size",
            pic.size == (cal["width"], cal["height"]),
            f"{pic.size}",
        )
        if args.raw_dir:
            raw = load_raw_frames(args.raw_dir, pic.size[0], pic.size[1])
            arr = np.asarray(pic.convert("RGB"))
            best = max((psnr(arr, r) for r in raw), default=0.0)
            print(f"PSNR_DB: {best:.2f}", flush=True)
            check(
                f"PSNR against the nearest raw frame >= {args.min_psnr} dB",
                best >= args.min_psnr,
                f"{best:.2f} dB over {len(raw)} raw frames",
            )

        await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(subs)}))
        await receive(ws, 0.5, subs)  # what was already on its way
        after = await receive(ws, 2.0, subs)
        check("no images after unsubscribe", not after.get(1), f"{len(after.get(1, []))}")

        # A client that never reads, next to one that does.
        host, port = args.url.split("//")[1].rstrip("/").rsplit(":", 1)
        stalled = stalled_client(host.strip("[]"), int(port), image_ch["id"])
        await ws.send(json.dumps({
            "op": "subscribe", "subscriptions": [{"id": 9, "channelId": image_ch["id"]}],
        }))
        await receive(ws, 3.0, {9: 0})  # the stalled one's buffers fill meanwhile
        rss0 = rss_kib(args.pid)
        samples = [rss0]
        count = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.stall_seconds:
            g = await receive(ws, 1.0, {9: 0})
            count += len(g.get(9, []))
            samples.append(rss_kib(args.pid))
        stall_fps = count / (time.monotonic() - t0)
        growth = (max(samples) - rss0) / 1024
        print(f"RSS_KIB_START: {rss0}", flush=True)
        print(f"RSS_KIB_MAX: {max(samples)}", flush=True)
        print(f"RSS_KIB_END: {samples[-1]}", flush=True)
        print(f"WS_FPS_BESIDE_STALLED: {stall_fps:.2f}", flush=True)
        check(
            f"RSS grows by < {args.max_rss_growth_mib} MiB beside a stalled client",
            growth < args.max_rss_growth_mib,
            f"{growth:.1f} MiB over {args.stall_seconds:.0f} s",
        )
        check(
            "a reading client keeps its rate beside a stalled one",
            # Half: the machine's load moves the rate by a third either way; a reader held up
            # by the stalled one would get next to nothing.
            stall_fps >= 0.5 * fps,
            f"{stall_fps:.2f} vs {fps:.2f} fps",
        )
        stalled.close()


if __name__ == "__main__":
    asyncio.run(main())
    passed = sum(results)
    failed = len(results) - passed
    print(f"foxglove: {passed} passed, {failed} failed")
    sys.exit(1 if failed or not results else 0)
