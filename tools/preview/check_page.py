#!/usr/bin/env python3
"""Checks the preview page in a real browser, and the MJPEG stream's limits
(tools/preview/test.sh starts the daemon and a headless Chromium, then runs this).

Browser part, over the DevTools protocol of the Chromium started with --remote-debugging-port
(PyPI `websockets`; no browser download, no framework):
  1. the page at / shows a card per camera with state, fps, drops, subscribers, size and K;
  2. each card's preview area shows the camera's picture: the screenshot of the <img> region,
     compared with the camera's raw frames (examples/dump_frames) resized to it, correlates
     highly (best over the frames) and has the same mean colour;
  3. the page updates: the frame number it shows changes between two looks.
HTTP part (plain sockets): the MJPEG stream's frame rate; past the stream limit a stream is
answered 503 while /metrics still answers; streams whose clients never read are dropped, so
their slots free again, without the daemon's RSS growing.

Prints `NAME: value` lines for the numbers and `N passed, N failed` at the end.
"""

import argparse
import asyncio
import base64
import io
import json
import socket
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import websockets
from PIL import Image

results = []


def check(name, ok, detail=""):
    results.append(ok)
    print(f"{'ok' if ok else 'FAIL'}: {name}{' (' + detail + ')' if detail else ''}", flush=True)


class Cdp:
    def __init__(self, ws):
        self.ws = ws
        self.next_id = 0

    async def call(self, method, **params):
        self.next_id += 1
        my = self.next_id
        await self.ws.send(json.dumps({"id": my, "method": method, "params": params}))
        while True:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), 30))
            if msg.get("id") == my:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    async def js(self, expr):
        r = await self.call("Runtime.evaluate", expression=expr, returnByValue=True,
                            awaitPromise=True)
        return r["result"].get("value")


def page_target(devtools_port):
    deadline = time.monotonic() + 20
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{devtools_port}/json/list") as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if pages:
                return pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("the browser's DevTools endpoint did not come up")
        time.sleep(0.2)


STATE_JS = """JSON.stringify([...document.querySelectorAll('.camera')].map(c => {
  const r = c.querySelector('img.preview').getBoundingClientRect();
  const v = k => c.querySelector('.v-' + k).textContent;
  return {name: c.dataset.camera, state: v('state'), fps: v('fps'), drops: v('drops'),
          subscribers: v('subscribers'), preview: v('preview'), size: v('size'), K: v('K'),
          D: v('D'), img: {x: r.x, y: r.y, w: r.width, h: r.height,
          natural: c.querySelector('img.preview').naturalWidth}};
}))"""


def raw_frames(directory):
    info = dict(
        line.split(" ", 1) for line in (Path(directory) / "camera_info.txt").read_text().splitlines()
    )
    w, h = int(info["width"]), int(info["height"])
    out = []
    for f in sorted(Path(directory).glob("*.rgb"))[:10]:
        a = np.frombuffer(f.read_bytes(), dtype=np.uint8)
        if a.size == w * h * 3:
            out.append(Image.fromarray(a.reshape(h, w, 3)))
    return out


def compare(shot, frames):
    """Best correlation and the mean-colour difference of that frame, shot vs resized frames."""
    s = np.asarray(shot.convert("RGB"), dtype=np.float64)
    best = (-1.0, 255.0)
    for f in frames:
        r = np.asarray(f.resize(shot.size, Image.BILINEAR), dtype=np.float64)
        a, b = s.ravel() - s.mean(), r.ravel() - r.mean()
        corr = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-9))
        colour = float(np.abs(s.reshape(-1, 3).mean(0) - r.reshape(-1, 3).mean(0)).max())
        if corr > best[0]:
            best = (corr, colour)
    return best


async def browser_checks(args):
    url = page_target(args.devtools_port)
    async with websockets.connect(url, max_size=64 << 20) as ws:
        cdp = Cdp(ws)
        await cdp.call("Page.enable")
        await cdp.call("Emulation.setDeviceMetricsOverride", width=1400, height=1200,
                       deviceScaleFactor=1, mobile=False)
        await cdp.call("Page.navigate", url=f"http://127.0.0.1:{args.port}/")
        # The script polls once a second and opens the streams when it sees "streaming".
        cams = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            await asyncio.sleep(1)
            cams = json.loads(await cdp.js(STATE_JS) or "[]")
            if len(cams) == len(args.camera) and all(
                c["state"].startswith("streaming") and c["img"]["natural"] > 0 for c in cams
            ):
                break
        check("a card per camera", sorted(c["name"] for c in cams) == sorted(args.camera),
              ", ".join(c["name"] for c in cams))
        for c in cams:
            print(f"CARD {c['name']}: {json.dumps(c)}", flush=True)
            check(f"{c['name']}: state streaming", c["state"].startswith("streaming"), c["state"])
            check(f"{c['name']}: fps, drops, subscribers shown",
                  c["fps"] not in ("", "–") and "pipeline" in c["drops"]
                  and c["subscribers"] not in ("", "–"))
            check(f"{c['name']}: calibration shown (size, K)",
                  "×" in c["size"] and len(c["K"].split()) == 9, f"{c['size']}")
            check(f"{c['name']}: preview picture loaded", c["img"]["natural"] > 0)
        await asyncio.sleep(1)
        for c in cams:
            r = c["img"]
            if r["w"] <= 0 or r["h"] <= 0:
                continue
            shot = await cdp.call("Page.captureScreenshot", format="png", clip={
                "x": r["x"], "y": r["y"], "width": r["w"], "height": r["h"], "scale": 1})
            img = Image.open(io.BytesIO(base64.b64decode(shot["data"])))
            img.save(Path(args.out) / f"preview-{c['name']}.png")
            corr, colour = compare(img, raw_frames(Path(args.raw) / c["name"]))
            print(f"PREVIEW_CORRELATION {c['name']}: {corr:.4f}", flush=True)
            print(f"PREVIEW_MEAN_COLOUR_DIFF {c['name']}: {colour:.2f}", flush=True)
            check(f"{c['name']}: the preview area shows the camera's picture",
                  corr >= 0.9 and colour <= 12, f"correlation {corr:.3f}, colour {colour:.1f}")
        # The page updates: the frame numbers it shows move on.
        before = {c["name"]: c["preview"] for c in json.loads(await cdp.js(STATE_JS))}
        await asyncio.sleep(3)
        after = {c["name"]: c["preview"] for c in json.loads(await cdp.js(STATE_JS))}
        for name in before:
            check(f"{name}: the page updates (frame number changes)",
                  before[name] != after.get(name), f"{before[name]} -> {after.get(name)}")
        # Leave the page: its streams would hold slots the limit checks below count on.
        await cdp.call("Page.navigate", url="about:blank")
        await asyncio.sleep(1)


def open_stream(port, camera, rcvbuf=None):
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", port))
    s.sendall(f"GET /cameras/{camera}/mjpeg HTTP/1.1\r\nHost: x\r\n\r\n".encode())
    return s


def status_of(s):
    s.settimeout(10)
    head = b""
    while b"\r\n" not in head:
        chunk = s.recv(1)
        if not chunk:
            break
        head += chunk
    return int(head.split()[1]) if head.startswith(b"HTTP/1.1 ") else 0


def stream_fps(port, camera, seconds):
    s = open_stream(port, camera)
    s.settimeout(10)
    data = b""
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        chunk = s.recv(1 << 16)
        if not chunk:
            break
        data += chunk
    s.close()
    return data.count(b"--pinhole-frame\r\n") / seconds, data


def rss_kib(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def http_checks(args):
    for cam in args.camera:
        fps, data = stream_fps(args.port, cam, 5.0)
        print(f"PREVIEW_FPS {cam}: {fps:.2f}", flush=True)
        check(f"{cam}: the MJPEG stream delivers", fps >= 1.0, f"{fps:.2f} fps")
        start = data.find(b"\xff\xd8")
        end = data.find(b"\xff\xd9", start)
        ok = start >= 0 and end > start
        if ok:
            Image.open(io.BytesIO(data[start : end + 2])).load()
        check(f"{cam}: a stream part is a JPEG", ok)
    cam = args.camera[0]
    rss0 = rss_kib(args.pid)
    # Clients that open a stream and never read: they hold every slot for a while...
    # (The browser's streams of the page it left may still hold slots for a moment: a stream
    # refused for that is opened again.)
    stalled = []
    deadline = time.monotonic() + 15
    while len(stalled) < args.max_streams and time.monotonic() < deadline:
        s = open_stream(args.port, cam, rcvbuf=4096)
        # The status line only: after it this client never reads again.
        if status_of(s) == 200:
            stalled.append(s)
        else:
            s.close()
            time.sleep(0.5)
    check("the stream limit's streams are served", len(stalled) == args.max_streams,
          f"{len(stalled)}")
    extra = open_stream(args.port, cam)
    code = status_of(extra)
    extra.close()
    check("past the stream limit a stream is refused with 503", code == 503, str(code))
    with urllib.request.urlopen(f"http://127.0.0.1:{args.port}/metrics", timeout=10) as r:
        check("/metrics answers while the streams are held", r.status == 200)
    # ...until their writes time out; the slots free and memory stays put.
    samples = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < args.stall_seconds:
        samples.append(rss_kib(args.pid))
        time.sleep(1)
    again = open_stream(args.port, cam)
    code = status_of(again)
    again.close()
    for s in stalled:
        s.close()
    growth = (max(samples) - rss0) / 1024
    print(f"STREAM_STALL_RSS_KIB: start {rss0} max {max(samples)}", flush=True)
    check("stalled stream clients are dropped (a new stream is served)", code == 200, str(code))
    check("RSS stays put beside stalled stream clients", growth < 32, f"{growth:.1f} MiB")
    # Bad requests get answers, not a crash.
    for path, want in [("/cameras/nope/mjpeg", 404), ("/cameras/a%2Fb/jpeg", 404),
                       ("/cameras/" + cam + "/what", 404)]:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{args.port}{path}", timeout=10)
            code = 200
        except urllib.error.HTTPError as e:
            code = e.code
        check(f"{path} answers {want}", code == want, str(code))
    with urllib.request.urlopen(f"http://127.0.0.1:{args.port}/cameras/{cam}/jpeg",
                                timeout=10) as r:
        Image.open(io.BytesIO(r.read())).load()
        check("/cameras/<name>/jpeg is a JPEG", r.headers["Content-Type"] == "image/jpeg")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True, help="the metrics server's port")
    ap.add_argument("--devtools-port", type=int, required=True)
    ap.add_argument("--camera", action="append", required=True)
    ap.add_argument("--raw", required=True, help="dump_frames output, a directory per camera")
    ap.add_argument("--pid", type=int, required=True)
    ap.add_argument("--out", required=True, help="where the screenshots go")
    ap.add_argument("--max-streams", type=int, default=4)
    ap.add_argument("--stall-seconds", type=float, default=12.0)
    args = ap.parse_args()
    asyncio.run(browser_checks(args))
    http_checks(args)


if __name__ == "__main__":
    main()
    passed = sum(results)
    failed = len(results) - passed
    print(f"preview: {passed} passed, {failed} failed")
    sys.exit(1 if failed or not results else 0)
