"""A websocket client that speaks viser's protocol as the page does, for tests over a real socket
(directly to a server.py or through a proxy): subprotocol ``viser-v<version>``, a first
ViewerCameraMessage (viser starts a session on it), every batch decoded (two little-endian
lengths, a zstd-compressed msgpack payload, raw buffers) and kept."""

from __future__ import annotations

import contextlib
import threading
import time

import msgspec.msgpack
import viser
import zstandard
from websockets.sync.client import connect

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (1.25, -1.05, 0.85),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 720,
    "image_width": 1280,
    "look_at": (0.25, 0.0, 0.3),
    "up_direction": (0.0, 0.0, 1.0),
}


class PageClient:
    """One headless tab: ``received`` holds every message, in order, with its arrival time."""

    def __init__(self, url: str) -> None:
        self.ws = connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, max_queue=None, open_timeout=30)
        self.received: list[tuple[float, dict]] = []
        self.frames = self.bytes = 0  #: websocket messages and their bytes, as they came
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.send(CAMERA)

    def _read(self) -> None:
        dctx = zstandard.ZstdDecompressor()
        with contextlib.suppress(Exception):
            while True:
                raw = self.ws.recv()
                n_inner, n_comp = int.from_bytes(raw[0:8], "little"), int.from_bytes(raw[8:16], "little")
                batch = msgspec.msgpack.decode(dctx.decompress(raw[16 : 16 + n_comp], max_output_size=n_inner))
                now = time.monotonic()
                with self._lock:
                    self.received.extend((now, m) for m in batch["messages"])
                    self.frames += 1
                    self.bytes += len(raw)

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def messages(self, kind: str | None = None) -> list[dict]:
        with self._lock:
            return [m for _, m in self.received if kind is None or m["type"] == kind]

    def uuid_of(self, kind: str, **props) -> str | None:
        """The uuid of the first element of ``kind`` whose props include ``props``."""
        for m in self.messages(kind):
            if all(m["props"].get(k) == v for k, v in props.items()):
                return m["uuid"]
        return None

    def markdown_updates(self) -> list[tuple[float, str]]:
        """(arrival time, text) of every markdown the page was sent, created or updated."""
        with self._lock:
            out = []
            for t, m in self.received:
                if m["type"] == "GuiMarkdownMessage":
                    out.append((t, m["props"]["_markdown"]))
                elif m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]:
                    out.append((t, m["updates"]["_markdown"]))
            return out

    def counts(self) -> tuple[int, int, int]:
        """(websocket frames, messages, bytes) received so far."""
        with self._lock:
            return self.frames, len(self.received), self.bytes

    def set_value(self, uuid: str, value) -> None:
        """What the page sends when the user changes an input."""
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def close(self) -> None:
        self.ws.close()
        self._reader.join(timeout=5)
