"""A minimal viser browser impersonator over the real websocket (no browser): sends the
messages a viser client sends (camera report, scene-node click, GUI value update) and decodes
what the server sends back. Used by test_app_ws.py and bench/bench_annotator.py.

viser has no public testing hooks; the wire format (msgpack dicts with a "type" field in, a
zstd-compressed msgpack window out) is viser 1.1's, checked against its infra/_infra.py.
"""

from __future__ import annotations

import threading
import time

import msgspec
import viser
import zstandard
from websockets.sync.client import connect


class FakeBrowser:
    def __init__(self, port: int, image_size=(1280, 800)):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          max_size=None, open_timeout=10)
        self.received: list[tuple[float, dict]] = []  # (perf_counter, message)
        self._cond = threading.Condition()
        self._dz = zstandard.ZstdDecompressor()
        self._closed = False
        self._thread = threading.Thread(target=self._recv_loop, daemon=True)
        self._thread.start()
        self.width, self.height = image_size

    def _recv_loop(self) -> None:
        while not self._closed:
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return
            if not isinstance(raw, bytes) or len(raw) < 16:
                continue
            n_inner = int.from_bytes(raw[:8], "little")
            n_comp = int.from_bytes(raw[8:16], "little")
            inner = msgspec.msgpack.decode(self._dz.decompress(raw[16:16 + n_comp], max_output_size=n_inner))
            now = time.perf_counter()
            with self._cond:
                self.received.extend((now, m) for m in inner.get("messages", ()))
                self._cond.notify_all()

    def send(self, msg: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(msg))

    def report_camera(self, position=(0.0, 0.0, -1.45), look_at=(0.0, 0.0, 0.0), fov=0.8727) -> None:
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                   "position": [float(x) for x in position], "fov": float(fov), "near": 0.01, "far": 100.0,
                   "image_height": self.height, "image_width": self.width,
                   "look_at": [float(x) for x in look_at], "up_direction": [0.0, -1.0, 0.0]})

    def click_node(self, name: str, owner: int, origin, direction) -> None:
        self.send({"type": "SceneNodeClickMessage", "name": name, "instance_index": None,
                   "ray_origin": [float(x) for x in origin], "ray_direction": [float(x) for x in direction],
                   "screen_pos": [0.5, 0.5], "modifier": None, "owner": str(owner)})

    def gui_update(self, uuid: str, value) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def wait_for(self, predicate, timeout: float = 5.0, since: int = 0):
        """First received (time, message) at index >= since matching predicate(message)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for t, m in self.received[since:]:
                    if predicate(m):
                        return t, m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError("no matching message from the server")
                self._cond.wait(left)

    def close(self) -> None:
        self._closed = True
        try:
            self.ws.close()
        except Exception:
            pass
        self._thread.join(2)


def wait_until(predicate, timeout: float = 10.0, interval: float = 0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(interval)
    raise TimeoutError("condition not met in time")
