"""Camera images from the SITL to the companion: raw RGB frames in UDP datagrams on loopback.

Why not BlueOS's RTP/H.264 on UDP 5600: an H.264 encoder and an RTP depayloader would add an
ffmpeg/GStreamer dependency and tens of ms of latency to a 128×128 image the runtime only reads
for goals and the object pose; raw frames cost nothing to encode, are lossless (the wrist-camera
pose estimate sees exactly what was rendered) and are lossy in the right way (a late frame is
dropped, never queued). Default port 5610, not 5600, so QGroundControl's video decoder never
tries to read them.

Wire format, little-endian: a 28-byte header ``magic b"AQIM", version u8 (1), camera u8 (index
in CAMERA_NAMES), frame u32, time_s f64 (sim time of the render), width u16, height u16, chunk u16,
n_chunks u16``, then bytes ``[chunk·CHUNK_BYTES, …)`` of the frame's height×width×3 uint8 RGB rows.
A frame is complete when all of its chunks arrived; a newer frame of the same camera drops the
older incomplete one. The receiver uses only numpy and the socket module.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

import numpy as np

CAMERA_NAMES = ("front", "wrist")  #: same order as sim.cameras.CAMERA_NAMES
CAMERA_PORT = 5610
MAGIC = b"AQIM"
VERSION = 1
HEADER = struct.Struct("<4sBBIdHHHH")
CHUNK_BYTES = 60_000  #: < 65 507, the largest UDP payload over IPv4


@dataclass(frozen=True)
class CameraFrame:
    camera: str
    frame: int
    time_s: float
    image: np.ndarray  # (H, W, 3) uint8 RGB


def encode_frame(camera: str, frame: int, time_s: float, image: np.ndarray) -> list[bytes]:
    """One image (H, W, 3) uint8 → the datagrams that carry it."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB image, found shape {img.shape}")
    h, w = img.shape[:2]
    raw = img.tobytes()
    n = max(1, -(-len(raw) // CHUNK_BYTES))
    cam = CAMERA_NAMES.index(camera)
    return [
        HEADER.pack(MAGIC, VERSION, cam, frame & 0xFFFFFFFF, float(time_s), w, h, i, n)
        + raw[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES]
        for i in range(n)
    ]


class CameraSender:
    """Sends frames to ``peer`` (host, port); a full socket buffer drops the frame, never blocks."""

    def __init__(self, peer: tuple[str, int] = ("127.0.0.1", CAMERA_PORT)) -> None:
        self.peer = peer
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self._frame = 0
        self.sent = 0
        self.dropped = 0

    def send(self, images: dict[str, np.ndarray], time_s: float) -> None:
        self._frame += 1
        for name, img in images.items():
            try:
                for d in encode_frame(name, self._frame, time_s, img):
                    self.sock.sendto(d, self.peer)
                self.sent += 1
            except OSError:  # nobody listening (ICMP refused) or buffer full: UDP is lossy by contract
                self.dropped += 1

    def close(self) -> None:
        self.sock.close()


class CameraReceiver:
    """The companion's end: ``poll()`` returns the frames completed since the last call."""

    def __init__(self, bind: tuple[str, int] = ("127.0.0.1", CAMERA_PORT)) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self._partial: dict[int, tuple[int, float, int, int, dict[int, bytes], int]] = {}
        self.malformed = 0
        self.incomplete = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def poll(self, max_datagrams: int = 512) -> list[CameraFrame]:
        out: list[CameraFrame] = []
        for _ in range(max_datagrams):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            frame = self._feed(data)
            if frame is not None:
                out.append(frame)
        return out

    def _feed(self, data: bytes) -> CameraFrame | None:
        if len(data) < HEADER.size:
            self.malformed += 1
            return None
        magic, version, cam, frame, t, w, h, chunk, n = HEADER.unpack_from(data)
        if magic != MAGIC or version != VERSION or cam >= len(CAMERA_NAMES) or chunk >= n:
            self.malformed += 1
            return None
        cur = self._partial.get(cam)
        if cur is None or cur[0] != frame:
            if cur is not None:
                self.incomplete += 1
            cur = (frame, t, w, h, {}, n)
            self._partial[cam] = cur
        elif (w, h, n) != (cur[2], cur[3], cur[5]):  # a chunk that disagrees with its frame's first
            self.malformed += 1
            return None
        cur[4][chunk] = data[HEADER.size:]
        if len(cur[4]) < n:
            return None
        del self._partial[cam]
        raw = b"".join(cur[4][i] for i in range(n))
        if len(raw) != w * h * 3:
            self.malformed += 1
            return None
        img = np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)
        return CameraFrame(CAMERA_NAMES[cam], frame, t, img)

    def close(self) -> None:
        self.sock.close()
