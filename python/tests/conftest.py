"""Fixtures of the pinhole package's tests: a daemon of their own, or one that is running.

By default the tests start `pinhole run` on the bundled 720p recording (JPEG stream on) with
a private PINHOLE_IPC_ROOT (a fresh 0700 directory), and restart it for the reconnect test.

Environment:
  PINHOLE_BIN          the daemon binary (default: <repo>/target/debug/pinhole)
  PINHOLE_DUMP_FRAMES  the reference reader (default: <repo>/target/debug/examples/dump_frames)
  PINHOLE_TEST_CAMERA  use this camera of an already running daemon (found the usual way:
                       $PINHOLE_IPC_ROOT, /run/pinhole/iceoryx2, /dev/shm/pinhole-<uid>);
                       start and restart nothing, and skip the tests that need to.
"""

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
RECORDING = REPO / "recordings" / "synth-720p-rggb12"
EXTERNAL_CAMERA = os.environ.get("PINHOLE_TEST_CAMERA") or None


def tool(env_name, default):
    path = Path(os.environ.get(env_name) or default)
    if not path.is_file():
        pytest.fail(
            f"{path} does not exist: build it (cargo build --bin pinhole --example dump_frames) "
            f"or point {env_name} at it"
        )
    return path


class Daemon:
    """`pinhole run` in the background with its own IPC root; restartable."""

    def __init__(self, binary, workdir, camera):
        self.binary = binary
        self.workdir = workdir
        self.camera = camera
        self.config = workdir / "daemon.toml"
        self.config.write_text(
            f"""[source]
path = "{RECORDING}"
pacing = "fixed"
rate = 10.0
loop = true

[output]
encode = "jpeg"

[publish]
enabled = true
camera = "{camera}"
"""
        )
        self.proc = None
        self.starts = 0

    def start(self):
        self.starts += 1
        log = open(self.workdir / f"daemon{self.starts}.log", "wb")
        self.proc = subprocess.Popen(
            [str(self.binary), "run", "--config", str(self.config)],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        log.close()

    def log(self):
        return (self.workdir / f"daemon{self.starts}.log").read_text(errors="replace")

    def kill9(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def wait_published(camera, daemon=None):
    """Waits (up to 120 s: a debug daemon on a busy machine) until `camera` delivers frames."""
    import pinhole

    deadline = time.monotonic() + 120
    last = None
    while time.monotonic() < deadline:
        if daemon is not None and daemon.proc.poll() is not None:
            pytest.fail(f"the daemon exited ({daemon.proc.returncode}):\n{daemon.log()}")
        try:
            with pinhole.Subscriber(camera, reconnect=False) as sub:
                frame = sub.next(timeout=2.0)
                if frame is not None:
                    frame.release()
                    return
        except (pinhole.NoSuchCamera, pinhole.DaemonGone) as e:
            last = e
        time.sleep(0.1)
    extra = f"\n{daemon.log()}" if daemon else ""
    pytest.fail(f"camera {camera} delivered no frame within 120 s ({last}){extra}")


@pytest.fixture(scope="session")
def daemon():
    """The daemon the tests may restart (None against an external daemon)."""
    if EXTERNAL_CAMERA:
        yield None
        return
    binary = tool("PINHOLE_BIN", REPO / "target" / "debug" / "pinhole")
    with tempfile.TemporaryDirectory(prefix="pinhole-pytest.") as tmp:
        work = Path(tmp)
        root = work / "ipc"
        root.mkdir(mode=0o700)
        old_root = os.environ.get("PINHOLE_IPC_ROOT")
        os.environ["PINHOLE_IPC_ROOT"] = str(root)
        d = Daemon(binary, work, f"pytest{os.getpid()}")
        d.start()
        try:
            wait_published(d.camera, d)
            yield d
        finally:
            d.stop()
            if old_root is None:
                os.environ.pop("PINHOLE_IPC_ROOT", None)
            else:
                os.environ["PINHOLE_IPC_ROOT"] = old_root


@pytest.fixture(scope="session")
def camera(daemon):
    if daemon is None:
        wait_published(EXTERNAL_CAMERA)
        return EXTERNAL_CAMERA
    return daemon.camera


@pytest.fixture(scope="session")
def dump_frames_bin():
    return tool("PINHOLE_DUMP_FRAMES", REPO / "target" / "debug" / "examples" / "dump_frames")


@pytest.fixture
def sub(camera):
    import pinhole

    with pinhole.Subscriber(camera) as s:
        yield s
