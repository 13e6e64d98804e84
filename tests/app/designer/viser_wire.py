"""A designer participant without a browser: a websocket client speaking viser 1.1.1's wire protocol.

It does what the shipped web client does on the wire and nothing more: offers the subprotocol
``viser-v<version>``, sends a camera message (the server counts a client as connected from its
first camera message), decodes the server's message windows and keeps the newest message per
scene node and GUI element, and can send the transform-control messages of a gizmo drag.

The wire format is viser's private one, so this module is pinned: it refuses any viser other than
:data:`PINNED_VISER`.  A window is ``[8 B msgpack size][8 B zstd size][zstd(msgpack)][pad][raw
buffers, 8-byte aligned]``; numpy arrays inside the msgpack are ``{"__binary_index": i, "dtype"}``
placeholders into the raw buffers.  Client messages are plain msgpack dicts with a ``type``.
"""

from __future__ import annotations

import asyncio
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import msgspec.msgpack
import numpy as np
import viser
import websockets.asyncio.client
import zstandard

PINNED_VISER = "1.1.1"
if viser.__version__ != PINNED_VISER:  # pragma: no cover - a guard, not a test
    raise ImportError(f"viser_wire speaks viser {PINNED_VISER}'s wire format, installed is {viser.__version__}")

_ZSTD = zstandard.ZstdDecompressor()


def decode_window(raw: bytes) -> list[dict[str, Any]]:
    """One server websocket message → its list of viser messages (arrays as numpy views)."""
    inner_len = int.from_bytes(raw[0:8], "little")
    comp_len = int.from_bytes(raw[8:16], "little")
    payload = msgspec.msgpack.decode(_ZSTD.decompress(raw[16:16 + comp_len], max_output_size=inner_len))
    offset = 16 + comp_len
    buffers: list[memoryview] = []
    mv = memoryview(raw)
    for n in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(mv[offset:offset + n])
        offset += n

    def fill(v: Any) -> Any:
        if isinstance(v, dict):
            if "__binary_index" in v and len(v) <= 3:
                return np.frombuffer(buffers[v["__binary_index"]], dtype=np.dtype(v["dtype"]))
            return {k: fill(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [fill(x) for x in v]
        return v

    return [fill(m) for m in payload["messages"]]


@dataclass
class WireParticipant:
    """One connection's view of the server: the newest message per scene node and GUI element.

    ``scene[name]`` is the node's creation message (``props`` updated by later
    ``SceneNodeUpdateMessage``\\ s); ``gui[uuid]`` likewise for GUI elements; ``arrivals[name]``
    is the ``time.perf_counter()`` at which a node was first created (client side).
    """

    url: str
    scene: dict[str, dict[str, Any]] = field(default_factory=dict)
    gui: dict[str, dict[str, Any]] = field(default_factory=dict)
    arrivals: dict[str, float] = field(default_factory=dict)
    positions: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    bytes_received: int = 0
    windows: int = 0
    connected_at: float | None = None
    reading: bool = True
    _ws: Any = None
    _task: asyncio.Task[None] | None = None
    _changed: asyncio.Event = field(default_factory=asyncio.Event)

    async def connect(self) -> None:
        self._ws = await websockets.asyncio.client.connect(
            self.url, subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            max_size=64 * 1024 * 1024, compression=None, max_queue=4,
        )
        self.connected_at = time.perf_counter()
        await self.send({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -30.0, 30.0],
            "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 720, "image_width": 1280,
            "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0],
        })
        self._task = asyncio.create_task(self._read())

    async def send(self, message: dict[str, Any]) -> None:
        await self._ws.send(msgspec.msgpack.encode(message))

    def freeze(self) -> None:
        """Stop reading (a frozen tab): the socket's buffers fill and the server's sends to it block."""
        self.reading = False

    async def _read(self) -> None:
        try:
            while True:
                while not self.reading:
                    await asyncio.sleep(0.05)
                raw = await self._ws.recv()
                assert isinstance(raw, bytes)
                self.bytes_received += len(raw)
                self.windows += 1
                now = time.perf_counter()
                for m in decode_window(raw):
                    self._apply(m, now)
                self._changed.set()
        except websockets.ConnectionClosed:
            self._changed.set()

    def _apply(self, m: dict[str, Any], now: float) -> None:
        t = m.get("type", "")
        if t == "SetPositionMessage":
            self.positions[m["name"]] = tuple(m["position"])  # type: ignore[assignment]
        elif t == "SceneNodeUpdateMessage":
            node = self.scene.get(m["name"])
            if node is not None:
                node.setdefault("props", {}).update(m["updates"])
        elif t == "RemoveSceneNodeMessage":  # viser 1.1.1's name of a node's removal
            self.scene.pop(m["name"], None)
        elif t == "GuiUpdateMessage":
            el = self.gui.get(m["uuid"])
            if el is not None:
                el.setdefault("props", {}).update(m["updates"])
        elif t == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif t.startswith("Gui") and "uuid" in m and "props" in m:
            self.gui[m["uuid"]] = m
        elif "name" in m and "props" in m:
            self.scene[m["name"]] = m
            self.arrivals.setdefault(m["name"], now)

    async def wait_for(self, predicate: Any, timeout: float) -> None:
        """Wait until ``predicate(self)`` holds (re-checked after every received window)."""
        deadline = time.perf_counter() + timeout
        while not predicate(self):
            left = deadline - time.perf_counter()
            if left <= 0:
                raise TimeoutError(f"condition not met within {timeout} s")
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), min(left, 1.0))
            except TimeoutError:
                pass

    def markdown(self) -> list[str]:
        """The content of every markdown element shown (for reading the panels)."""
        return [str(e["props"].get("_markdown", "")) for e in self.gui.values()
                if e.get("type") == "GuiMarkdownMessage"]

    def vertices(self, name: str) -> np.ndarray | None:
        """The (N, 3) vertices of a mesh node, or None if there is no such node."""
        node = self.scene.get(name)
        if node is None:
            return None
        return np.asarray(node["props"]["vertices"], dtype=np.float32).reshape(-1, 3)

    async def drag(self, name: str, positions: list[tuple[float, float, float]], wxyz: tuple[float, ...],
                   pause_s: float = 0.06) -> None:
        """Drag gizmo ``name`` through ``positions`` the way the web client does (start, updates, end)."""
        owner = self.scene[name].get("owner", "")
        await self.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": owner})
        for p in positions:
            await self.send({"type": "TransformControlsUpdateMessage", "name": name, "wxyz": list(wxyz),
                             "position": list(p), "owner": owner})
            await asyncio.sleep(pause_s)  # the web client sends at most every 50 ms
        await self.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": owner})

    def upload_button(self) -> str:
        """The uuid of the page's (first) upload button."""
        return next(u for u, e in self.gui.items() if e.get("type") == "GuiUploadButtonMessage")

    async def start_upload(self, size: int, parts: int, filename: str = "f.xml") -> str:
        """Announce an upload of ``size`` bytes in ``parts`` parts to the upload button; its transfer id."""
        tid = str(uuid.uuid4())
        await self.send({"type": "FileTransferStartUpload", "source_component_uuid": self.upload_button(),
                         "transfer_uuid": tid, "filename": filename, "mime_type": "text/xml", "part_count": parts,
                         "size_bytes": size})
        return tid

    async def send_part(self, tid: str, index: int, content: bytes) -> None:
        """Part ``index`` of the upload ``tid``."""
        await self.send({"type": "FileTransferPart", "source_component_uuid": self.upload_button(),
                         "transfer_uuid": tid, "part_index": index, "content": content})

    async def upload(self, data: bytes, filename: str, chunk: int = 512 * 1024) -> None:
        """What the web client's upload button sends for a file: the start, then its parts."""
        parts = [data[i:i + chunk] for i in range(0, len(data), chunk)]
        tid = await self.start_upload(len(data), len(parts), filename)
        for i, part in enumerate(parts):
            await self.send_part(tid, i, part)

    async def set_value(self, uuid_: str, value: Any) -> None:
        """What a GUI input sends when the participant changes it. viser handles one connection's
        messages in order, so once the server shows this value, it has handled every earlier message."""
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid_, "updates": {"value": value}})

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, websockets.ConnectionClosed):
                pass


def with_one_participant(write_check: Any, body: Any) -> None:
    """``await body(designer, p, cd)`` with a :class:`app.designer.server.DesignerServer` (fake
    planner, the test scenarios, ``write_check``), one participant ``p`` whose page has its upload
    button and, when ``write_check`` locks saving, its token field, and ``cd``, its session."""
    from app.designer.seams import FileLibrary
    from app.designer.server import DesignerServer

    from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for

    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None,
                              write_check=write_check)
    port = designer.start()
    labels = {"Facilitator token"} if write_check is not None else set()

    def ready(q: WireParticipant) -> bool:
        shown = {e["props"].get("label") for e in q.gui.values()}
        return any(e.get("type") == "GuiUploadButtonMessage" for e in q.gui.values()) and labels <= shown

    try:
        async def run() -> None:
            p = WireParticipant(f"ws://127.0.0.1:{port}")
            await p.connect()
            await p.wait_for(ready, WAIT_CEILING_S)  # the page arrives in parts
            await asyncio.to_thread(wait_for, lambda: len(designer.clients) == 1)
            await body(designer, p, next(iter(designer.clients.values())))
            await p.close()

        asyncio.run(run())
    finally:
        designer.stop()
