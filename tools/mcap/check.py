#!/usr/bin/env python3
"""Checks an MCAP file written by `pinhole record --mcap` with the PyPI readers (`mcap`,
`mcap-protobuf-support`), independent of the Rust writer.

  check.py FILE --camera NAME --kind raw|jpeg|png|h264 [--count N | --min-count N]
           [--raw-dir DIR] [--recording DIR] [--recover]

Checks: the Foxglove schemas (protobuf) on /NAME/image and /NAME/calibration; zstd chunks
with a chunk index (unless --recover); every message decodes; each image's log time equals
its timestamp and rises; a calibration before the first image, equal to DIR/camera_info.txt
(what examples/dump_frames wrote from the daemon's camera_info) when --raw-dir is given; raw
images byte-equal to one of the raw frames in --raw-dir, JPEG/PNG/H.264 decoding to within a
PSNR floor of one; with --recording, log times equal the recording's timestamps in order.
--recover reads the file as a crashed recorder left it: sequentially, up to the first record
that is cut off (what `mcap recover` keeps), and checks what it got.
Prints one summary line.
"""

import argparse
import hashlib
import io
import sys
import tomllib
from pathlib import Path

import numpy as np
from mcap.reader import DecodedMessageTuple, make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

SCHEMAS = {
    "raw": "foxglove.RawImage",
    "jpeg": "foxglove.CompressedImage",
    "png": "foxglove.CompressedImage",
    "h264": "foxglove.CompressedVideo",
}


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def read_camera_info(path):
    info = {}
    for line in path.read_text().splitlines():
        key, *vals = line.split()
        info[key] = vals
    return info


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--camera", required=True)
    ap.add_argument("--kind", required=True, choices=sorted(SCHEMAS))
    ap.add_argument("--count", type=int)
    ap.add_argument("--min-count", type=int, default=1)
    ap.add_argument("--raw-dir")
    ap.add_argument("--recording")
    ap.add_argument("--recover", action="store_true")
    ap.add_argument("--min-psnr", type=float, default=30.0)
    args = ap.parse_args()

    image_topic, calib_topic = f"/{args.camera}/image", f"/{args.camera}/calibration"
    data = Path(args.file).read_bytes()
    messages, cut = [], None
    if args.recover:
        # Record by record, as `mcap recover` does: a chunk's messages come out once the
        # whole chunk has been read, so a cut-off chunk yields none of them.
        schemas, channels, decoders = {}, {}, {}
        factory = DecoderFactory()
        try:
            for r in StreamReader(io.BytesIO(data)).records:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    ch = channels[r.channel_id]
                    sc = schemas[ch.schema_id]
                    if sc.id not in decoders:
                        decoders[sc.id] = factory.decoder_for(ch.message_encoding, sc)
                    messages.append(DecodedMessageTuple(sc, ch, r, decoders[sc.id](r.data)))
        except Exception as e:  # the record the kill cut off
            cut = f"{type(e).__name__}: {e}"
    else:
        reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        assert summary.chunk_indexes, "no chunk index"
        comp = {c.compression for c in summary.chunk_indexes}
        assert comp == {"zstd"}, f"chunk compression {comp}"
        names = {summary.schemas[c.schema_id].name for c in summary.channels.values() if c.topic == image_topic}
        assert names == {SCHEMAS[args.kind]}, f"image schema {names}"
        cal = {summary.schemas[c.schema_id].name for c in summary.channels.values() if c.topic == calib_topic}
        assert cal == {"foxglove.CameraCalibration"}, f"calibration schema {cal}"
        for c in summary.channels.values():
            assert c.message_encoding == "protobuf", c.message_encoding
            assert summary.schemas[c.schema_id].encoding == "protobuf"
        messages = list(reader.iter_decoded_messages())

    images = [m for m in messages if m.channel.topic == image_topic]
    calibs = [m for m in messages if m.channel.topic == calib_topic]
    if args.recover:
        assert all(m.schema.name == SCHEMAS[args.kind] for m in images)
    n = len(images)
    if args.count is not None:
        assert n == args.count, f"{n} images, wanted {args.count}"
    assert n >= args.min_count, f"{n} images, wanted at least {args.min_count}"
    assert calibs, "no calibration message"
    assert calibs[0].message.log_time <= images[0].message.log_time, "calibration after the first image"

    last = -1
    for m in images:
        ts = m.decoded_message.timestamp
        t = ts.seconds * 1_000_000_000 + ts.nanos
        assert t == m.message.log_time, f"timestamp {t} != log time {m.message.log_time}"
        assert m.message.log_time > last, "log times rise"
        last = m.message.log_time
    if args.recording:
        rec = tomllib.loads((Path(args.recording) / "recording.toml").read_text())
        want = [f["timestamp_ns"] for f in rec["frames"]][:n]
        got = [m.message.log_time for m in images]
        assert got == want, f"log times {got}, recording's {want}"

    raws = {}
    if args.raw_dir:
        raw_dir = Path(args.raw_dir)
        for p in raw_dir.glob("*.rgb"):
            raws[hashlib.sha256(p.read_bytes()).hexdigest()] = p
        info = read_camera_info(raw_dir / "camera_info.txt")
        c = calibs[-1].decoded_message
        assert (c.width, c.height) == (int(info["width"][0]), int(info["height"][0]))
        assert c.distortion_model == info["distortion_model"][0]
        for key, field in (("K", c.K), ("D", c.D), ("R", c.R), ("P", c.P)):
            assert list(field) == [float(v) for v in info[key]], f"calibration {key}"
        assert c.frame_id == args.camera

    def closest(rgb):
        best = 0.0
        for p in raws.values():
            ref = np.fromfile(p, dtype=np.uint8)
            if ref.size == rgb.size:
                best = max(best, psnr(rgb.reshape(-1), ref))
        return best

    values = []
    if args.kind == "raw":
        for m in images:
            d = m.decoded_message
            assert d.encoding == "rgb8" and d.step == d.width * 3, (d.encoding, d.step)
            assert len(d.data) == d.step * d.height
            if raws:
                h = hashlib.sha256(d.data).hexdigest()
                assert h in raws, "a raw image equal to none of the subscriber's frames"
    elif args.kind in ("jpeg", "png"):
        from PIL import Image

        for m in images:
            d = m.decoded_message
            assert d.format == args.kind, d.format
            rgb = np.asarray(Image.open(io.BytesIO(d.data)).convert("RGB"))
            if raws:
                values.append(closest(rgb))
    else:
        import av

        codec = av.CodecContext.create("h264", "r")
        pics = []
        for i, m in enumerate(images):
            d = m.decoded_message
            assert d.format == "h264", d.format
            if i == 0:
                # A file's video starts at an IDR with its parameter sets: SPS, PPS, IDR.
                b = bytes(d.data)
                types = [b[j + 3] & 0x1F for j in range(len(b) - 3) if b[j : j + 3] == b"\x00\x00\x01"]
                assert types[:3] == [7, 8, 5], f"first access unit's NAL types {types}"
            pics.extend(codec.decode(av.Packet(bytes(d.data))))
        pics.extend(codec.decode(None))
        assert len(pics) == n, f"{len(pics)} pictures from {n} access units"
        if raws:
            for p in pics:
                values.append(closest(p.to_ndarray(format="rgb24")))
    if values:
        assert min(values) >= args.min_psnr, f"PSNR {min(values):.2f} < {args.min_psnr}"
    psnr_text = f", PSNR min {min(values):.2f} dB" if values else ""
    cut_text = f", cut off at: {cut}" if cut else ""
    print(f"mcap ok: {n} {args.kind} images, {len(calibs)} calibrations{psnr_text}{cut_text}")


if __name__ == "__main__":
    try:
        main()
    except AssertionError as e:
        sys.exit(f"mcap check failed: {e}")
