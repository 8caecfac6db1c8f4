"""The pinhole package against a real daemon (conftest.py says which)."""

import gc
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import pinhole

from conftest import EXTERNAL_CAMERA, wait_published

WAIT = 30.0  # seconds a test waits for a frame before it calls the daemon stuck


def next_frame(sub):
    frame = sub.next(timeout=WAIT)
    assert frame is not None, f"no frame of {sub.camera} within {WAIT} s"
    return frame


def parse_camera_info(path):
    info = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(" ")
        if key in ("K", "D", "R", "P"):
            info[key] = [float(v) for v in rest.split()]
        elif key == "distortion_model":
            info[key] = rest
        else:
            info[key] = int(rest)
    return info


def test_bytes_and_camera_info_equal_the_rust_readers(camera, dump_frames_bin):
    with tempfile.TemporaryDirectory(prefix="pinhole-dump.") as tmp:
        out = Path(tmp)
        with pinhole.Subscriber(camera) as sub:
            ours = {}
            reader = subprocess.Popen(
                [str(dump_frames_bin), camera, "6", str(out)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            # Read alongside the Rust reader until it has its frames (and a few more, for the
            # last ones it got).
            try:
                while reader.poll() is None or len(ours) < 8:
                    with next_frame(sub) as frame:
                        ours[frame.sequence] = (frame.image.tobytes(), frame.timestamp_ns)
                    if len(ours) > 200:
                        break
            finally:
                stdout, stderr = reader.communicate(timeout=60)
            assert reader.returncode == 0, f"dump_frames failed: {stderr}"
            info = sub.camera_info(timeout=5.0)

        theirs = {}
        for line in stdout.splitlines():
            _, seq, ts = line.split()
            theirs[int(seq)] = int(ts)
        common = sorted(set(ours) & set(theirs))
        assert len(common) >= 3, f"too few common sequences: ours {sorted(ours)}, theirs {sorted(theirs)}"
        for seq in common:
            pixels, ts = ours[seq]
            assert ts == theirs[seq]
            assert pixels == (out / f"{seq}.rgb").read_bytes(), f"frame {seq} differs"

        ref = parse_camera_info(out / "camera_info.txt")
        assert info is not None
        assert info["width"] == ref["width"] and info["height"] == ref["height"]
        assert info["distortion_model"] == ref["distortion_model"]
        assert info["calibration_id"] == ref["calibration_id"]
        shapes = {"K": (3, 3), "R": (3, 3), "P": (3, 4), "D": (len(ref["D"]),)}
        for key, shape in shapes.items():
            assert info[key].shape == shape and info[key].dtype == np.float64
            assert info[key].ravel().tolist() == ref[key], key


def mapping_of(address):
    """(path, perms) of the /proc/self/maps line that holds `address`."""
    with open("/proc/self/maps") as maps:
        for line in maps:
            parts = line.split()
            start, end = (int(x, 16) for x in parts[0].split("-"))
            if start <= address < end:
                return (parts[5] if len(parts) > 5 else ""), parts[1]
    return None, None


def test_image_is_a_read_only_view_of_the_shared_memory(sub):
    with next_frame(sub) as frame:
        img = frame.image
        assert img.shape == (frame.height, frame.width, 3) and img.dtype == np.uint8
        assert img.strides == (frame.stride, 3, 1)
        assert frame.image is img, "one array per frame"
        assert not img.flags.owndata and not img.flags.writeable
        assert isinstance(img.base, pinhole.FrameBuffer)
        path, perms = mapping_of(img.ctypes.data)
        root = os.path.realpath(pinhole.ipc_root())
        assert path is not None, "the array's buffer is in no mapping"
        assert os.path.realpath(path).startswith(root + os.sep), (path, root)
        # The last pixel lies in the same file: the whole frame is in shared memory.
        end_path, _ = mapping_of(img.ctypes.data + img.nbytes - 1)
        assert end_path == path
        with pytest.raises(ValueError):
            img[0, 0, 0] = 1
        with pytest.raises(ValueError):
            img.setflags(write=True)
        # Views and slices of it are views of the same memory.
        crop = img[10:20, 30:40]
        assert crop.base is img and not crop.flags.writeable


def test_frame_attributes(sub):
    with next_frame(sub) as frame:
        now = time.monotonic_ns()
        assert 0 < frame.timestamp_ns <= frame.publish_ns <= frame.received_ns <= now
        assert frame.latency_ns == frame.received_ns - frame.timestamp_ns
        assert frame.transport_latency_ns == frame.received_ns - frame.publish_ns
        # Wall time: the same clock as time.time_ns() (a sanity bound, not a timing one).
        assert abs(frame.wall_time_ns - time.time_ns()) < 24 * 3600 * 10**9
        assert frame.camera == sub.camera
        assert frame.stride == frame.width * 3
        assert isinstance(frame.calibration_id, int)
        assert frame.gap >= 0 and isinstance(frame.first_after_reconnect, bool)
        assert len(frame.wb_gains) == 3
        assert frame.intrinsics is None or len(frame.intrinsics) == 4
        assert frame.driver_sequence is None or frame.driver_sequence >= 0
        assert frame.exposure is None or frame.exposure > 0
        assert repr(frame).startswith("<pinhole.Frame ")
    assert sub.received >= 1


def test_released_frame_raises_and_its_array_stays_valid(sub):
    frame = next_frame(sub)
    img = frame.image
    copy = img.copy()
    seq = frame.sequence
    frame.release()
    assert frame.released
    with pytest.raises(pinhole.FrameReleased, match=f"frame {seq} .*was released"):
        frame.sequence
    with pytest.raises(pinhole.FrameReleased):
        frame.image
    assert issubclass(pinhole.FrameReleased, pinhole.Error)
    frame.release()  # twice is harmless
    # The array keeps the sample: still the same bytes, and still counted as held.
    assert np.array_equal(img, copy)
    assert sub.held_frames == 1
    del img
    gc.collect()
    assert sub.held_frames == 0


def test_with_block_and_garbage_collection_release(sub):
    with next_frame(sub) as frame:
        assert sub.held_frames == 1
    assert frame.released and sub.held_frames == 0
    frame = next_frame(sub)
    assert sub.held_frames == 1
    del frame
    gc.collect()
    assert sub.held_frames == 0


def test_a_third_frame_is_refused_with_frames_held(sub):
    a = next_frame(sub)
    b = next_frame(sub)
    assert a.sequence != b.sequence
    with pytest.raises(pinhole.FramesHeld, match="2 frames are still held.*release one"):
        sub.next(timeout=1.0)
    with pytest.raises(pinhole.FramesHeld):
        sub.try_next()
    assert issubclass(pinhole.FramesHeld, pinhole.Error)
    # An array counts like its frame.
    img = a.image
    a.release()
    with pytest.raises(pinhole.FramesHeld):
        sub.next(timeout=1.0)
    del img
    c = next_frame(sub)
    assert c.sequence > b.sequence
    b.release()
    c.release()


def test_timeout_returns_none(sub):
    # Empty the queue, then ask without waiting until no frame is there (at 10 fps almost
    # always at once).
    for _ in range(200):
        frame = sub.next(timeout=0.0)
        if frame is None:
            break
        frame.release()
    else:
        pytest.fail("next(timeout=0) never returned None")
    frame = sub.try_next()  # None, or a frame that came meanwhile
    if frame is not None:
        frame.release()
    with pytest.raises(ValueError, match="timeout=-1"):
        sub.next(timeout=-1)


def test_threads_share_a_subscriber(sub):
    got, errors = [], []

    def reader():
        try:
            for _ in range(3):
                with next_frame(sub) as frame:
                    got.append(frame.sequence)
        except Exception as e:  # reported below, with the thread's error
            errors.append(e)

    threads = [threading.Thread(target=reader) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(got) == 6 and len(set(got)) == 6, got


def test_iteration_and_close(camera):
    sub = pinhole.Subscriber(camera)
    for frame in sub:
        with frame:
            assert frame.image.shape[2] == 3
        break
    kept = next_frame(sub)
    img = kept.image
    sub.close()
    with pytest.raises(pinhole.Error, match="closed"):
        sub.next(timeout=0.1)
    # Frames taken before close stay readable.
    assert kept.sequence >= 0 and img.sum() >= 0
    kept.release()


def test_no_such_camera_names_the_cameras_published(camera):
    with pytest.raises(pinhole.NoSuchCamera) as e:
        pinhole.Subscriber("no-such-camera-here")
    msg = str(e.value)
    assert "no camera `no-such-camera-here`" in msg
    assert camera in msg and "pinhole run" in msg
    assert isinstance(e.value, pinhole.Error)
    with pytest.raises(ValueError, match="camera name"):
        pinhole.Subscriber("bad/name")


def test_opencv_takes_the_array_as_it_is(sub):
    if os.environ.get("PINHOLE_REQUIRE_OPENCV") == "1":
        import cv2
    else:
        cv2 = pytest.importorskip("cv2")
    with next_frame(sub) as frame:
        bgr = cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)
        assert np.array_equal(bgr, frame.image[:, :, ::-1])
        gray = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        assert gray.shape == (frame.height, frame.width)
        info = sub.camera_info()
        if info is not None:
            small = cv2.resize(frame.image, (64, 36))
            assert small.shape == (36, 64, 3)


def test_encoded_stream(camera):
    try:
        enc = pinhole.EncodedSubscriber(camera, codec="jpeg")
    except pinhole.Error as e:
        if EXTERNAL_CAMERA and "no jpeg stream" in str(e):
            pytest.skip(f"the running daemon publishes no JPEG stream: {e}")
        raise
    frame = enc.next(timeout=WAIT)
    assert frame is not None, "no JPEG frame"
    assert frame.data[:2] == b"\xff\xd8" and frame.codec == "jpeg"
    assert frame.width > 0 and frame.height > 0 and frame.timestamp_ns > 0
    enc.close()
    with pytest.raises(pinhole.Error, match="closed"):
        enc.next(timeout=0.1)
    assert frame.data[:2] == b"\xff\xd8"  # a copy: still there
    with pytest.raises(ValueError, match="codec"):
        pinhole.EncodedSubscriber(camera, codec="gif")


def test_status_and_list_cameras(camera):
    cameras = {c["camera"]: c for c in pinhole.list_cameras()}
    assert camera in cameras
    assert cameras[camera]["publishers"] >= 1
    assert cameras[camera]["layout_version"] == str(pinhole.LAYOUT_VERSION)
    status = None
    for _ in range(30):
        status = pinhole.status(camera)
        if status is not None:
            break
    assert status is not None, "the daemon published no status"
    assert status["state"] in ("starting", "streaming")
    assert status["frames_published"] >= 0 and status["age_s"] >= 0
    assert pinhole.status("no-such-camera-here") is None


def test_reconnects_across_a_daemon_restart(daemon):
    if daemon is None:
        pytest.skip("PINHOLE_TEST_CAMERA: the daemon is not ours to restart")
    sub = pinhole.Subscriber(daemon.camera)
    final = pinhole.Subscriber(daemon.camera, reconnect=False)
    old = next_frame(sub)
    old_img = old.image
    old_copy = old_img.copy()
    old.release()

    daemon.kill9()
    # No daemon: the reconnecting subscriber times out with None ...
    while (f := sub.next(timeout=0.5)) is not None:
        f.release()  # frames that were queued before the kill
    assert not sub.connected
    # ... and the other one says the daemon is gone.
    with pytest.raises(pinhole.DaemonGone, match="daemon is gone"):
        while True:
            f = final.next(timeout=WAIT)
            assert f is not None, "reconnect=False never raised DaemonGone"
            f.release()

    # A thread waits for the next frame while this one runs: the wait released the GIL.
    # (Were the GIL held, this thread would sleep until the waiter's 120 s are up, and then
    # find first_call_done set.)
    result = {}
    entered = threading.Event()
    first_call_done = threading.Event()

    def wait_for_frame():
        entered.set()
        result["frame"] = sub.next(timeout=120.0)
        first_call_done.set()

    waiter = threading.Thread(target=wait_for_frame)
    waiter.start()
    entered.wait()
    time.sleep(0.2)  # lets the waiter into next(); not a bound on anything
    busy = sum(range(100_000))  # Python code, which needs the GIL
    assert busy > 0
    assert not first_call_done.is_set(), "next() returned while no daemon ran"

    daemon.start()
    waiter.join()
    frame = result["frame"]
    assert frame is not None, f"no frame after the restart:\n{daemon.log()}"
    with frame:
        assert frame.first_after_reconnect
        assert frame.image.shape == old_copy.shape
    assert sub.connected and sub.reconnects == 1
    # The old daemon's frame stays readable through its array.
    assert np.array_equal(old_img, old_copy)
    del old_img
    with next_frame(sub) as frame:
        assert not frame.first_after_reconnect
    sub.close()
    final.close()
    wait_published(daemon.camera, daemon)
