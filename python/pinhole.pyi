"""Read the pinhole daemon's developed frames zero-copy, as read-only numpy arrays.

Same rules as the Rust subscriber library: the IPC root is $PINHOLE_IPC_ROOT, else
/run/pinhole/iceoryx2 (the packaged daemon: members of group `pinhole` may read), else
/dev/shm/pinhole-<uid> (a daemon of your own).
"""

from types import TracebackType
from typing import Iterator, List, Literal, Optional, Tuple, TypedDict, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "LAYOUT_VERSION",
    "Error",
    "NoSuchCamera",
    "DaemonGone",
    "AccessDenied",
    "VersionMismatch",
    "FramesHeld",
    "FrameReleased",
    "Subscriber",
    "Frame",
    "FrameBuffer",
    "EncodedSubscriber",
    "EncodedFrame",
    "status",
    "list_cameras",
    "ipc_root",
]
__version__: str
LAYOUT_VERSION: int

class Error(Exception):
    """Base class of every error of this module; the message says what to do."""

class NoSuchCamera(Error):
    """Nobody publishes the camera (the message lists the cameras that are published)."""

class DaemonGone(Error):
    """The daemon stopped or crashed (only with reconnect=False, or from an EncodedSubscriber)."""

class AccessDenied(Error):
    """This user may not read the daemon's frames; the message names the group to join."""

class VersionMismatch(Error):
    """The daemon shares frames in another layout version than this package reads."""

class FramesHeld(Error):
    """The subscriber holds the most frames it may (two); release one first."""

class FrameReleased(Error):
    """The frame was released; its attributes can no longer be read."""

class _CameraInfo(TypedDict):
    width: int
    height: int
    distortion_model: str
    calibration_id: int
    K: npt.NDArray[np.float64]  # (3, 3)
    D: npt.NDArray[np.float64]  # (n,)
    R: npt.NDArray[np.float64]  # (3, 3)
    P: npt.NDArray[np.float64]  # (3, 4)

class _CameraStatus(TypedDict):
    state: str
    reason: str
    fps: float
    subscribers: int
    frames_published: int
    frames_dropped: int
    driver_dropped: int
    frames_bad: int
    reconnects: int
    restarts: int
    age_s: float

class _CameraEntry(TypedDict):
    camera: str
    layout_version: str
    publishers: int
    subscribers: int

@final
class Frame:
    """One developed frame, in the daemon's shared memory until released.

    Use it in a `with` block or call release(); garbage collection releases it too. A
    subscriber holds at most two frames at a time (a frame counts until it is released and
    all arrays taken from it are gone). Every attribute except `camera` and `released`
    raises FrameReleased after release().
    """

    @property
    def image(self) -> npt.NDArray[np.uint8]:
        """(height, width, 3) uint8 RGB, read-only, a view of the shared memory (no copy).
        The array keeps the frame's memory alive as long as it exists, also after release()."""
    def release(self) -> None: ...
    @property
    def released(self) -> bool: ...
    def __enter__(self) -> "Frame": ...
    def __exit__(
        self,
        exc_type: Optional[type],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> bool: ...
    @property
    def camera(self) -> str: ...
    @property
    def sequence(self) -> int: ...
    @property
    def timestamp_ns(self) -> int:
        """CLOCK_MONOTONIC at capture, ns (comparable with time.monotonic_ns())."""
    @property
    def wall_time_ns(self) -> int:
        """Wall clock at capture, ns since the epoch (comparable with time.time_ns())."""
    @property
    def publish_ns(self) -> int: ...
    @property
    def received_ns(self) -> int: ...
    @property
    def latency_ns(self) -> int:
        """Capture to receive, ns."""
    @property
    def transport_latency_ns(self) -> int:
        """Publish to receive, ns."""
    @property
    def gap(self) -> int:
        """Frames missed just before this one."""
    @property
    def first_after_reconnect(self) -> bool: ...
    @property
    def resumed(self) -> bool: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def stride(self) -> int: ...
    @property
    def calibration_id(self) -> int: ...
    @property
    def exposure(self) -> Optional[float]: ...
    @property
    def gain(self) -> Optional[float]: ...
    @property
    def wb_gains(self) -> Tuple[float, float, float]: ...
    @property
    def intrinsics(self) -> Optional[Tuple[float, float, float, float]]:
        """(fx, fy, cx, cy) valid for these pixels, or None."""
    @property
    def driver_sequence(self) -> Optional[int]: ...
    @property
    def driver_dropped(self) -> int: ...
    @property
    def pipeline_dropped(self) -> int: ...
    @property
    def recorded_ns(self) -> Optional[int]: ...

@final
class FrameBuffer:
    """The `base` of a frame's arrays (keeps the shared memory alive)."""

    @property
    def __array_interface__(self) -> dict: ...

@final
class Subscriber:
    """Receives one camera's frames.

    reconnect=True (the default): a daemon that stops, crashes or restarts is waited for;
    next() returns None until it is back. reconnect=False: next() raises DaemonGone.
    """

    def __new__(cls, camera: str, *, reconnect: bool = True) -> "Subscriber": ...
    @property
    def camera(self) -> str: ...
    @property
    def reconnect(self) -> bool: ...
    def camera_info(self, timeout: Optional[float] = 0.0) -> Optional[_CameraInfo]: ...
    def next(self, timeout: Optional[float] = None) -> Optional[Frame]:
        """The next frame within `timeout` seconds (None: no limit), else None.
        The GIL is released while waiting."""
    def try_next(self) -> Optional[Frame]: ...
    def has_frame(self) -> bool: ...
    @property
    def received(self) -> int: ...
    @property
    def dropped(self) -> int: ...
    @property
    def reconnects(self) -> int: ...
    @property
    def connected(self) -> bool: ...
    @property
    def held_frames(self) -> int: ...
    def close(self) -> None: ...
    def __enter__(self) -> "Subscriber": ...
    def __exit__(
        self,
        exc_type: Optional[type],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> bool: ...
    def __iter__(self) -> Iterator[Frame]: ...
    def __next__(self) -> Frame: ...

@final
class EncodedFrame:
    @property
    def data(self) -> bytes:
        """The complete JPEG or PNG file."""
    @property
    def camera(self) -> str: ...
    @property
    def codec(self) -> str: ...
    @property
    def sequence(self) -> int: ...
    @property
    def timestamp_ns(self) -> int: ...
    @property
    def wall_time_ns(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def calibration_id(self) -> int: ...
    @property
    def gap(self) -> int: ...

@final
class EncodedSubscriber:
    """The daemon's encoded stream (its config sets output.encode = "jpeg" or "png")."""

    def __new__(
        cls, camera: str, codec: Literal["jpeg", "jpg", "png"] = "jpeg"
    ) -> "EncodedSubscriber": ...
    @property
    def camera(self) -> str: ...
    @property
    def codec(self) -> str: ...
    def next(self, timeout: Optional[float] = None) -> Optional[EncodedFrame]: ...
    def close(self) -> None: ...
    def __enter__(self) -> "EncodedSubscriber": ...
    def __exit__(
        self,
        exc_type: Optional[type],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> bool: ...
    def __iter__(self) -> Iterator[EncodedFrame]: ...
    def __next__(self) -> EncodedFrame: ...

def status(camera: str) -> Optional[_CameraStatus]: ...
def list_cameras() -> List[_CameraEntry]: ...
def ipc_root() -> str: ...
