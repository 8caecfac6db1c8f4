#!/usr/bin/env python3
"""pinhole's cameras as ROS 2 topics, checked by foreign readers: PyPI eclipse-zenoh receives
and PyPI rosbags (its ROS2_JAZZY type store) deserialises and hashes.

  loopback   the rmw_zenoh layout: a Zenoh router (here eclipse-zenoh in router mode, in place
             of rmw_zenohd) that the daemon, started *before* it, reaches as a client; a reader
             through the router. Checks the liveliness tokens (design.md's layout, rosbags'
             RIHS01 hashes, the GID as XXH3-128 of the token), the data keys, Image (stamp =
             the frame's capture time, rgb8, step, bytes equal to the Rust subscriber's frame of
             that stamp), CameraInfo (equal to the shared camera_info, same stamp), the
             attachment (sequence rising by one, 16-byte GID), CompressedImage (decodes to the
             frame), and that a stopped (SIGSTOPped) reader leaves the daemon's RSS flat.
  netns      across hosts: the daemon in one network namespace as a Zenoh peer listening on a
             veth address, the reader in another; frames arrive, the link is cut (veth down) and
             restored, frames arrive again, the daemon's RSS stays flat.
  measure    frames per second and latency (capture to receive, and publish to receive) at
             720p and 1080p over loopback and, as root, over the veth pair.

usage: test_ros2.py [--bin target/debug/pinhole] [--dump target/debug/examples/dump_frames]
                    [loopback] [netns] [measure]
"""

import argparse
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

REPO = Path(__file__).resolve().parents[2]
REC_720 = REPO / "recordings" / "synth-720p-rggb12"
REC_1080 = REPO / "recordings" / "synth-1080p-bggr10"
TYPES = get_typestore(Stores.ROS2_JAZZY)
MSG = {
    "Image": "sensor_msgs/msg/Image",
    "CameraInfo": "sensor_msgs/msg/CameraInfo",
    "CompressedImage": "sensor_msgs/msg/CompressedImage",
}


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconfig(mode, connect=(), listen=()):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def rss_kib(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


class Daemon:
    def __init__(self, binary, work, recording, ros2, rate=10.0, camera="front", prefix=(), extra=""):
        self.work = work
        self.ipc = work / "ipc"
        self.ipc.mkdir(mode=0o700, exist_ok=True)
        cfg = work / "daemon.toml"
        cfg.write_text(
            f"""[source]
path = "{recording}"
pacing = "fixed"
rate = {rate}
loop = true

[output]
encode = "jpeg"

[publish]
enabled = true
camera = "{camera}"
frame_id = "{camera}_optical"

[ros2]
enabled = true
{ros2}
{extra}
"""
        )
        self.env = dict(os.environ, PINHOLE_IPC_ROOT=str(self.ipc))
        self.log = open(work / "daemon.log", "wb")
        self.proc = subprocess.Popen(
            [*prefix, str(binary), "run", "--config", str(cfg)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env=self.env,
        )

    def text(self):
        return (self.work / "daemon.log").read_text(errors="replace")

    def alive(self):
        return self.proc.poll() is None

    def stop(self):
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def daemon_pid(d):
    """The pinhole process itself (under `ip netns exec` it is a child)."""
    if Path(f"/proc/{d.proc.pid}/comm").read_text().strip() == "pinhole":
        return d.proc.pid
    out = subprocess.run(["pgrep", "-P", str(d.proc.pid)], capture_output=True, text=True)
    pids = out.stdout.split()
    return int(pids[0]) if pids else d.proc.pid


def parse_token(key):
    """A liveliness token by design.md's layout."""
    p = key.split("/")
    check(p[0] == "@ros2_lv", f"token outside the @ros2_lv space: {key}")
    t = {
        "domain": int(p[1]),
        "zid": p[2],
        "node": p[3],
        "entity": p[4],
        "kind": p[5],
        "enclave": p[6].replace("%", "/"),
        "namespace": p[7].replace("%", "/"),
        "node_name": p[8],
    }
    if t["kind"] != "NN":
        check(len(p) == 13, f"a publisher's token has 13 parts: {key}")
        t.update(topic=p[9].replace("%", "/"), type=p[10], hash=p[11], qos=p[12], key=key)
    else:
        check(len(p) == 9, f"a node's token has 9 parts: {key}")
    return t


def tokens(session, domain, want, timeout=20):
    deadline = time.time() + timeout
    found = []
    while time.time() < deadline:
        found = [
            parse_token(str(r.ok.key_expr))
            for r in session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=2.0)
            if r.ok is not None
        ]
        if sum(t["kind"] == "MP" for t in found) >= want:
            return found
        time.sleep(0.3)
    fail(f"{want} publisher tokens did not appear within {timeout} s; got {found}")


class Collector:
    """Samples of one key, with their arrival time."""

    def __init__(self, session, key):
        self.items = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        now = time.time_ns()
        att = sample.attachment
        with self.lock:
            self.items.append((sample.payload.to_bytes(), att.to_bytes() if att else b"", now))

    def wait(self, n, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            with self.lock:
                if len(self.items) >= n:
                    return list(self.items)
            time.sleep(0.05)
        with self.lock:
            return list(self.items)

    def count(self):
        with self.lock:
            return len(self.items)


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def attachment(att):
    check(len(att) == 33, f"the attachment is 33 bytes, not {len(att)}")
    seq, ts = struct.unpack_from("<qq", att)
    check(att[16] == 16, f"GID length byte {att[16]}, not 16")
    return seq, ts, att[17:]


def rihs01_gid(token):
    h = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", h & (2**64 - 1), h >> 64)


def dumped(dump_dir):
    """The Rust subscriber's frames: capture_wall_ns -> (sequence, bytes)."""
    out = {}
    for line in (dump_dir / "stamps.txt").read_text().splitlines():
        seq, wall = line.split()
        out[int(wall)] = (int(seq), (dump_dir / f"{seq}.rgb").read_bytes())
    return out


def read_info(path):
    info = {}
    for line in path.read_text().splitlines():
        key, *rest = line.split()
        info[key] = rest
    return info


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else 10 * np.log10(255.0**2 / mse)


def loopback(args):
    work = Path(tempfile.mkdtemp(prefix="pinhole-ros2-"))
    port = free_port()
    domain = 3
    daemon = Daemon(
        args.bin,
        work,
        REC_720,
        f'domain_id = {domain}\nnamespace = "/lab"\nmode = "client"\n'
        f'connect = ["tcp/127.0.0.1:{port}"]\n',
    )
    router = reader = None
    try:
        # The daemon starts before the router, as on a box where rmw_zenohd comes up later.
        time.sleep(2)
        check(daemon.alive(), f"the daemon exited without a router:\n{daemon.text()}")
        router = zenoh.open(zconfig("router", listen=[f"tcp/127.0.0.1:{port}"]))
        reader = zenoh.open(zconfig("client", connect=[f"tcp/127.0.0.1:{port}"]))

        found = tokens(reader, domain, 3)
        nodes = [t for t in found if t["kind"] == "NN"]
        pubs = {t["topic"]: t for t in found if t["kind"] == "MP"}
        check(len(nodes) == 1, f"one node token, got {nodes}")
        n = nodes[0]
        check(
            (n["namespace"], n["node_name"], n["enclave"]) == ("/lab", "pinhole", "/"),
            f"node token {n}",
        )
        want = {
            "/lab/front/image_raw": "Image",
            "/lab/front/camera_info": "CameraInfo",
            "/lab/front/image_raw/compressed": "CompressedImage",
        }
        check(set(pubs) == set(want), f"publisher topics {sorted(pubs)}")
        for topic, name in want.items():
            t = pubs[topic]
            check(t["type"] == f"sensor_msgs::msg::dds_::{name}_", f"{topic}: type {t['type']}")
            check(t["hash"] == TYPES.hash_rihs01(MSG[name]), f"{topic}: hash {t['hash']}")
            check(t["qos"] == "2::,5:,:,:,,", f"{topic}: QoS {t['qos']}")
            check(t["zid"] == n["zid"] and t["node"] == n["node"], f"{topic}: not the node's")
        print(f"tokens: node {n['namespace']}/{n['node_name']} zid {n['zid']}, {len(pubs)} publishers")

        keys = {
            name: f"{domain}/{topic.lstrip('/')}/{pubs[topic]['type']}/{pubs[topic]['hash']}"
            for topic, name in want.items()
        }
        images = Collector(reader, keys["Image"])
        infos = Collector(reader, keys["CameraInfo"])
        jpegs = Collector(reader, keys["CompressedImage"])
        dump_dir = work / "dump"
        dump = subprocess.run(
            [str(args.dump), "front", "30", str(dump_dir)],
            env=daemon.env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        check(dump.returncode == 0, f"dump_frames: {dump.stderr}")
        got = images.wait(10, 20)
        check(len(got) >= 10, f"10 images over Zenoh, got {len(got)}")
        ref = dumped(dump_dir)
        matched = 0
        seqs = []
        for payload, att, _ in got:
            msg = TYPES.deserialize_cdr(payload, MSG["Image"])
            check(msg.encoding == "rgb8", f"encoding {msg.encoding}")
            check((msg.width, msg.height) == (1280, 720), f"size {msg.width}x{msg.height}")
            check(msg.step == 3 * msg.width, f"step {msg.step}")
            check(msg.is_bigendian == 0, "is_bigendian")
            check(msg.header.frame_id == "front_optical", f"frame_id {msg.header.frame_id}")
            seq, ts, gid = attachment(att)
            check(gid == rihs01_gid(pubs["/lab/front/image_raw"]["key"]), "image GID")
            check(ts >= stamp_ns(msg.header), "the source timestamp precedes the capture")
            seqs.append(seq)
            r = ref.get(stamp_ns(msg.header))
            if r is not None:
                check(bytes(msg.data) == r[1], f"frame {r[0]}: pixels differ from the subscriber's")
                matched += 1
        check(matched >= 5, f"only {matched} images matched a Rust subscriber frame by stamp")
        # Images are big enough for Zenoh to drop one when the machine is busy (best effort):
        # their numbers only rise; the small camera_info messages below must rise by one.
        check(all(b > a for a, b in zip(seqs, seqs[1:])), f"image sequence not rising: {seqs}")
        print(f"images: {len(got)} received, {matched} equal to the Rust subscriber's, seq {seqs[0]}..{seqs[-1]}")

        info_ref = read_info(dump_dir / "camera_info.txt")
        got_info = infos.wait(5, 10)
        check(got_info, "no camera_info")
        image_stamps = {stamp_ns(TYPES.deserialize_cdr(p, MSG["Image"]).header) for p, _, _ in got}
        same_stamp = 0
        info_seqs = [attachment(att)[0] for _, att, _ in got_info]
        check(
            info_seqs == list(range(info_seqs[0], info_seqs[0] + len(info_seqs))),
            f"camera_info attachment sequence does not rise by one: {info_seqs}",
        )
        for payload, att, _ in got_info:
            m = TYPES.deserialize_cdr(payload, MSG["CameraInfo"])
            check((m.width, m.height) == (1280, 720), f"camera_info size {m.width}x{m.height}")
            check(m.distortion_model == info_ref["distortion_model"][0], m.distortion_model)
            for field in "KDRP":
                got_v = [float(v) for v in getattr(m, field.lower() if field != "D" else "d")]
                ref_v = [float(v) for v in info_ref[field]]
                check(got_v == ref_v, f"camera_info {field}: {got_v} != {ref_v}")
            same_stamp += stamp_ns(m.header) in image_stamps
        check(same_stamp >= 5, f"camera_info and image stamps agree only {same_stamp} times")
        print(f"camera_info: {len(got_info)} received, K/D/R/P equal to the shared camera_info")

        got_jpeg = jpegs.wait(5, 20)
        check(len(got_jpeg) >= 5, f"5 compressed images, got {len(got_jpeg)}")
        import cv2

        best = 0.0
        for payload, att, _ in got_jpeg:
            m = TYPES.deserialize_cdr(payload, MSG["CompressedImage"])
            check(m.format == "rgb8; jpeg compressed bgr8", f"format {m.format}")
            bgr = cv2.imdecode(np.frombuffer(bytes(m.data), np.uint8), cv2.IMREAD_COLOR)
            check(bgr is not None and bgr.shape == (720, 1280, 3), "the JPEG does not decode")
            r = ref.get(stamp_ns(m.header))
            if r is not None:
                raw = np.frombuffer(r[1], np.uint8).reshape(720, 1280, 3)
                best = max(best, psnr(bgr[:, :, ::-1], raw))
        check(best > 30, f"no JPEG within 30 dB of its raw frame (best {best:.1f})")
        print(f"compressed: {len(got_jpeg)} received, PSNR against the raw frame {best:.1f} dB")

        # A reader that stops reading: its process stopped, its socket unread.
        stalled = subprocess.Popen(
            [sys.executable, __file__, "--reader", f"tcp/127.0.0.1:{port}", keys["Image"]],
            stdout=subprocess.PIPE,
            text=True,
        )
        stalled.stdout.readline()  # "ready"
        pid = daemon.proc.pid
        before = rss_kib(pid)
        stalled.send_signal(signal.SIGSTOP)
        n0 = images.count()
        samples = []
        for _ in range(10):
            time.sleep(1)
            samples.append(rss_kib(pid))
        n1 = images.count()
        stalled.send_signal(signal.SIGCONT)
        stalled.kill()
        stalled.wait()
        check(n1 - n0 >= 5, f"the live reader got {n1 - n0} frames in 10 s beside a stopped one")
        growth = max(samples) - before
        check(growth < 64 * 1024, f"daemon RSS grew {growth} KiB beside a stopped reader: {samples}")
        print(
            f"stopped reader: daemon RSS {before} KiB before, max {max(samples)} KiB over 10 s; "
            f"the other reader got {n1 - n0} frames meanwhile"
        )
        check(daemon.alive(), f"the daemon died:\n{daemon.text()}")
    finally:
        for s in (reader, router):
            if s is not None:
                s.close()
        daemon.stop()
    log = daemon.text()
    check("panicked" not in log, f"panic in the daemon log:\n{log}")
    shutil.rmtree(work, ignore_errors=True)
    print("loopback: ok")


def reader_main(endpoint, key, report=False, seconds=None):
    """A reader process: prints `ready`, then (with report) one JSON line per second."""
    s = zenoh.open(zconfig("client", connect=[endpoint]))
    lock = threading.Lock()
    stats = {"n": 0, "lat": [], "tlat": [], "bytes": 0}

    def on(sample):
        now = time.time_ns()
        payload = sample.payload
        att = sample.attachment.to_bytes() if sample.attachment else b""
        # The stamp sits right after the encapsulation header.
        head = payload.to_bytes()[:12] if report else b""
        with lock:
            stats["n"] += 1
            if report and len(att) == 33:
                sec, nsec = struct.unpack_from("<iI", head, 4)
                stats["lat"].append(now - (sec * 1_000_000_000 + nsec))
                stats["tlat"].append(now - struct.unpack_from("<q", att, 8)[0])
                stats["bytes"] += len(payload)

    sub = s.declare_subscriber(key, on)
    print("ready", flush=True)
    start = time.time()
    while seconds is None or time.time() - start < seconds:
        time.sleep(1)
        if report:
            with lock:
                print(json.dumps({"t": round(time.time() - start, 1), **stats}), flush=True)
                stats.update(n=0, lat=[], tlat=[], bytes=0)
    sub.undeclare()
    s.close()


NS_A, NS_B = "pinhole-ros2-a", "pinhole-ros2-b"
ADDR_A, ADDR_B = "10.231.7.1", "10.231.7.2"


def sh(*cmd):
    subprocess.run(cmd, check=True)


def netns_up():
    netns_down()
    sh("ip", "netns", "add", NS_A)
    sh("ip", "netns", "add", NS_B)
    sh("ip", "link", "add", "ph-ros2-a", "netns", NS_A, "type", "veth", "peer", "name", "ph-ros2-b", "netns", NS_B)
    for ns, dev, addr in ((NS_A, "ph-ros2-a", ADDR_A), (NS_B, "ph-ros2-b", ADDR_B)):
        sh("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
        sh("ip", "-n", ns, "link", "set", dev, "up")
        sh("ip", "-n", ns, "link", "set", "lo", "up")


def netns_down():
    for ns in (NS_A, NS_B):
        subprocess.run(["ip", "netns", "del", ns], stderr=subprocess.DEVNULL)


def remote_reader(endpoint, key, seconds=None):
    cmd = ["ip", "netns", "exec", NS_B, sys.executable, __file__, "--reader", endpoint, key, "--report"]
    if seconds:
        cmd += ["--seconds", str(seconds)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    check(p.stdout.readline().strip() == "ready", "the remote reader did not start")
    return p


def image_key(topic="front/image_raw", domain=0):
    return f"{domain}/{topic}/sensor_msgs::msg::dds_::Image_/{TYPES.hash_rihs01(MSG['Image'])}"


def netns(args):
    if os.geteuid() != 0 or shutil.which("ip") is None:
        print("netns: skipped (needs root and iproute2)")
        return
    work = Path(tempfile.mkdtemp(prefix="pinhole-ros2-ns-"))
    netns_up()
    endpoint = f"tcp/{ADDR_A}:7447"
    daemon = Daemon(
        args.bin,
        work,
        REC_720,
        f'mode = "peer"\nconnect = []\nlisten = ["{endpoint}"]\nallow_remote = true\n',
        prefix=("ip", "netns", "exec", NS_A),
    )
    reader = None
    try:
        time.sleep(2)
        check(daemon.alive(), f"the daemon did not start:\n{daemon.text()}")
        reader = remote_reader(endpoint, image_key())
        pid = daemon_pid(daemon)

        def lines(seconds):
            out = []
            end = time.time() + seconds
            while time.time() < end:
                out.append(json.loads(reader.stdout.readline()))
            return out

        first = lines(4)
        got = sum(x["n"] for x in first)
        check(got >= 10, f"frames across the veth pair: {got} in 4 s")
        before = rss_kib(pid)
        # Longer than Zenoh's 10 s lease: the reader's session to the daemon is closed, and it
        # must connect again by itself when the link comes back.
        sh("ip", "-n", NS_A, "link", "set", "ph-ros2-a", "down")
        cut = lines(12)
        during = rss_kib(pid)
        sh("ip", "-n", NS_A, "link", "set", "ph-ros2-a", "up")
        after_lines = lines(15)
        after = rss_kib(pid)
        resumed = sum(x["n"] for x in after_lines[-5:])
        check(resumed >= 10, f"frames after the link came back: {[x['n'] for x in after_lines]}")
        check(after - before < 64 * 1024 and during - before < 64 * 1024, f"RSS {before} -> {during} -> {after} KiB")
        print(
            f"netns: {got} frames in 4 s across the veth pair; link cut for 12 s "
            f"({sum(x['n'] for x in cut)} frames then), {resumed} in the last 5 s after; "
            f"daemon RSS {before} -> {during} -> {after} KiB"
        )
        check(daemon.alive(), f"the daemon died:\n{daemon.text()}")
    finally:
        if reader is not None:
            reader.kill()
            reader.wait()
        daemon.stop()
        netns_down()
    shutil.rmtree(work, ignore_errors=True)
    print("netns: ok")


def measure_one(args, recording, where, rate):
    work = Path(tempfile.mkdtemp(prefix="pinhole-ros2-m-"))
    if where == "veth":
        netns_up()
        endpoint = f"tcp/{ADDR_A}:7447"
        ros2 = f'mode = "peer"\nconnect = []\nlisten = ["{endpoint}"]\nallow_remote = true\n'
        prefix = ("ip", "netns", "exec", NS_A)
    else:
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        ros2 = f'mode = "peer"\nconnect = []\nlisten = ["{endpoint}"]\n'
        prefix = ()
    # A light ISP (bilinear, no undistortion), so that what is measured is the transport, not
    # how fast this build develops a frame.
    light = '[isp]\ndemosaic = "bilinear"\n[isp.undistort]\nenabled = false\n'
    daemon = Daemon(args.bin, work, recording, ros2, rate=rate, prefix=prefix, extra=light)
    try:
        time.sleep(3)
        if where == "veth":
            p = remote_reader(endpoint, image_key(), seconds=12)
        else:
            p = subprocess.Popen(
                [sys.executable, __file__, "--reader", endpoint, image_key(), "--report", "--seconds", "12"],
                stdout=subprocess.PIPE,
                text=True,
            )
            p.stdout.readline()
        rows = [json.loads(l) for l in p.stdout]
        p.wait()
        rows = rows[3:]  # warm-up
        n = sum(r["n"] for r in rows)
        secs = len(rows)
        lat = sorted(x for r in rows for x in r["lat"])
        tlat = sorted(x for r in rows for x in r["tlat"])
        mb = sum(r["bytes"] for r in rows) / 1e6
        pct = lambda v, q: v[min(len(v) - 1, int(q * len(v)))] / 1e6 if v else float("nan")
        print(
            f"| {recording.name} | {where} | {rate:.0f} | {n / secs:.1f} | {mb / secs:.0f} | "
            f"{pct(lat, 0.5):.1f} | {pct(lat, 0.95):.1f} | {pct(tlat, 0.5):.1f} | {pct(tlat, 0.95):.1f} |",
            flush=True,
        )
    finally:
        daemon.stop()
        if where == "veth":
            netns_down()
        shutil.rmtree(work, ignore_errors=True)


def measure(args):
    print("| recording | link | camera fps | received fps | MB/s | capture→receive p50 ms | p95 | publish→receive p50 ms | p95 |")
    print("|---|---|---|---|---|---|---|---|---|")
    links = ["loopback"] + (["veth"] if os.geteuid() == 0 and shutil.which("ip") else [])
    for rec in (REC_720, REC_1080):
        for where in links:
            for rate in (30.0, 60.0):
                measure_one(args, rec, where, rate)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", type=Path, default=REPO / "target" / "debug" / "pinhole")
    ap.add_argument("--dump", type=Path, default=REPO / "target" / "debug" / "examples" / "dump_frames")
    ap.add_argument("--reader", nargs=2, metavar=("ENDPOINT", "KEY"))
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--seconds", type=float)
    ap.add_argument("phases", nargs="*", default=["loopback", "netns"])
    args = ap.parse_args()
    if args.reader:
        reader_main(*args.reader, report=args.report, seconds=args.seconds)
        return
    for tool in (args.bin, args.dump):
        check(tool.is_file(), f"{tool} is missing: cargo build --features ros2 --bin pinhole --example dump_frames")
    for phase in args.phases:
        {"loopback": loopback, "netns": netns, "measure": measure}[phase](args)


if __name__ == "__main__":
    main()
