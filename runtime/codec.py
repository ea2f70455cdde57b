"""Wire format: a fixed prefix, a JSON header, then raw numpy buffers.

Layout: ``b"RVDM" | u16 version | u32 header length | header JSON | padding | buffers``.
The header names the message type, its scalar fields, and for every array its dtype, shape,
offset and encoding. Decoding maps arrays onto the payload with `np.frombuffer` (no copy);
optional per-link compression (`Compression`) stores depth images as PNG and colour images as
PNG or JPEG, or leaves colour out (`depth_only`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from rvdslam.runtime.messages import Message

MAGIC = b"RVDM"
WIRE_VERSION = 1
_PREFIX = struct.Struct("<4sHI")
_ALIGN = 64
COMPRESSIONS = ("none", "png", "jpeg")


@dataclass(frozen=True)
class Compression:
    """How an output's images travel to other processes.

    `codec` none sends arrays raw; png and jpeg compress images: depth (HxW uint16) always as
    PNG at `level` (lossless), colour (HxWx3 uint8) as PNG at `level` or JPEG at `quality`.
    `depth_only`: colour images in fields that may be None are not sent (they arrive as None).
    """

    codec: str = "none"
    quality: int = 90  # JPEG quality of colour images, 1-100
    level: int = 1  # PNG compression level, 0-9 (1: fast, about as small as 3 on our frames)
    depth_only: bool = False

    def to_dict(self) -> dict[str, Any]:
        """As written in a graph file (`graph_schema.parse_compression` reads it back)."""
        out: dict[str, Any] = {"codec": self.codec, "level": self.level}
        if self.codec == "jpeg":
            out["quality"] = self.quality
        return out | ({"depth_only": True} if self.depth_only else {})


NONE = Compression()


class CodecError(ValueError):
    """A payload that is not a message of this wire version."""


def padding(n: int) -> int:
    """The zero bytes after `n` bytes that align what follows them."""
    return (-n) % _ALIGN


def _is_colour(arr: np.ndarray) -> bool:
    return arr.dtype == np.uint8 and arr.ndim == 3 and arr.shape[2] == 3


def _compress(arr: np.ndarray, c: Compression) -> tuple[bytes, str] | None:
    """Image arrays as PNG/JPEG bytes, or None to send raw."""
    if c.codec == "none" or arr.ndim not in (2, 3):
        return None
    import cv2

    png = [cv2.IMWRITE_PNG_COMPRESSION, c.level]
    if arr.dtype == np.uint16 and arr.ndim == 2:
        ok, buf = cv2.imencode(".png", arr, png)
        return (buf.tobytes(), "png") if ok else None
    if _is_colour(arr):
        bgr = arr[..., ::-1]
        if c.codec == "jpeg":
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, c.quality])
            return (buf.tobytes(), "jpeg") if ok else None
        ok, buf = cv2.imencode(".png", bgr, png)
        return (buf.tobytes(), "png") if ok else None
    return None


def _left_out(f: dataclasses.Field, value: np.ndarray, c: Compression) -> bool:
    """Whether `depth_only` leaves this array out: a colour image the message may lack."""
    return c.depth_only and f.default is None and _is_colour(value)


def _decompress(raw: memoryview | np.ndarray, encoding: str) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CodecError(f"corrupt {encoding} buffer in message")
    return img[..., ::-1].copy() if img.ndim == 3 else img


@dataclass
class Layout:
    """A message laid out for the wire: its header and the array buffers that follow it
    (each padded to `_ALIGN`), `size` bytes in all; `arrays` names each array's own buffer
    (shared memory places them itself: `runtime.shm`)."""

    header: dict[str, Any]
    buffers: list[bytes | memoryview]
    size: int
    arrays: list[tuple[str, bytes | memoryview]] = dataclasses.field(default_factory=list)

    def joined(self) -> bytes:
        """The whole payload: framed header, then the buffers."""
        return b"".join([frame_header(self.header), *self.buffers])


def layout(
    msg: Message, meta: dict[str, Any] | None = None, compression: Compression | str = NONE
) -> Layout:
    """The header and array buffers of a message, without joining them (`encode` joins them;
    shared memory writes them into a slot instead, `runtime.shm`)."""
    c = Compression(compression) if isinstance(compression, str) else compression
    fields: dict[str, Any] = {}
    arrays: dict[str, list[Any]] = {}
    buffers: list[bytes | memoryview] = []
    named: list[tuple[str, bytes | memoryview]] = []
    offset = 0
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        if isinstance(value, np.ndarray) and _left_out(f, value, c):
            continue  # the field's default (None) stands in for it at the other end
        if isinstance(value, np.ndarray):
            packed = _compress(value, c)
            if packed is None:
                data = np.ascontiguousarray(value)
                raw: bytes | memoryview = data.data.cast("B") if data.size else b""
                encoding = "raw"
            else:
                raw, encoding = packed
            arrays[f.name] = [value.dtype.str, list(value.shape), offset, len(raw), encoding]
            buffers.append(raw)
            named.append((f.name, raw))
            pad = padding(len(raw))
            if pad:
                buffers.append(b"\0" * pad)
            offset += len(raw) + pad
        else:
            fields[f.name] = value
    header = {"type": type(msg).__name__, "fields": fields, "arrays": arrays, "meta": meta or {}}
    return Layout(header, buffers, offset, named)


def frame_header(header: dict[str, Any]) -> bytes:
    """The prefix and JSON header, padded so that the buffers after it are aligned."""
    raw = json.dumps(header, separators=(",", ":")).encode()
    head = _PREFIX.pack(MAGIC, WIRE_VERSION, len(raw)) + raw
    return head + b"\0" * padding(len(head))


def encode(
    msg: Message, meta: dict[str, Any] | None = None, compression: Compression | str = NONE
) -> bytes:
    """Serialise a message (plus runtime metadata such as capture time) to bytes;
    `compression` is a `Compression` or just a codec name."""
    return layout(msg, meta, compression).joined()


def encode_control(kind: str, meta: dict[str, Any] | None = None) -> bytes:
    """A data-less control marker (for example end of stream) in the same framing."""
    header = json.dumps({"type": None, "control": kind, "meta": meta or {}}).encode()
    return _PREFIX.pack(MAGIC, WIRE_VERSION, len(header)) + header


def parse(payload: bytes | bytearray | memoryview) -> tuple[dict[str, Any], memoryview]:
    """The header of a payload and the bytes after it (where its arrays are, unless the
    header says they are in shared memory: `runtime.shm`)."""
    view = memoryview(payload)
    if len(view) < _PREFIX.size:
        raise CodecError(f"payload of {len(view)} bytes is too short for a message")
    magic, version, hlen = _PREFIX.unpack_from(view)
    if magic != MAGIC:
        raise CodecError("payload is not an rvdslam message (bad magic)")
    if version != WIRE_VERSION:
        raise CodecError(
            f"message wire version {version} but this rvdslam speaks {WIRE_VERSION}: "
            "run the same rvdslam version on every machine"
        )
    start = _PREFIX.size
    if start + hlen > len(view):
        raise CodecError(f"header of {hlen} bytes runs past the payload's {len(view)}")
    try:
        header = json.loads(bytes(view[start : start + hlen]))
    except ValueError as exc:
        raise CodecError(f"header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise CodecError("header is not a JSON object")
    base = start + hlen
    return header, view[min(len(view), base + padding(base)) :]


def message_class(header: dict[str, Any]) -> type[Message]:
    """The message type a header names."""
    name = header.get("type")
    cls = Message.registry.get(name) if isinstance(name, str) else None
    if cls is None:  # a type of a catalog nobody has imported yet in this process
        from rvdslam.runtime.registry import catalog

        catalog()
        cls = Message.registry.get(name) if isinstance(name, str) else None
    if cls is None:
        raise CodecError(f"unknown message type {name!r}")
    return cls


def build(header: dict[str, Any], body: memoryview | np.ndarray) -> Message:
    """The message of a header whose arrays are in `body` (raw ones as views, no copy);
    an array that would reach outside `body` is refused."""
    cls = message_class(header)
    try:
        values = dict(header["fields"])
        arrays = header["arrays"].items()
    except (KeyError, TypeError, AttributeError) as exc:
        raise CodecError(f"header lacks fields or arrays: {exc}") from exc
    for name, spec in arrays:
        dtype, shape, off, nbytes, encoding = _array_spec(name, spec, len(body))
        if encoding == "raw":  # a view at its offset: one call, no slice of `body` first
            count = nbytes // dtype.itemsize
            arr = np.frombuffer(body, dtype, count, off) if nbytes else np.empty(0, dtype)
            values[name] = arr.reshape(shape)
        else:
            values[name] = _decompress(body[off : off + nbytes], encoding).reshape(shape)
    try:
        return cls(**values)
    except TypeError as exc:
        raise CodecError(f"fields do not make a {cls.__name__}: {exc}") from exc


@functools.lru_cache(maxsize=64)
def _dtype(name: str) -> np.dtype:
    """`np.dtype(name)`, remembered: a message names the same few each time."""
    return np.dtype(name)


def _array_spec(name: str, spec: Any, room: int) -> tuple[np.dtype, list[int], int, int, str]:
    """One array's (dtype, shape, offset, bytes, encoding), checked against `room` bytes."""
    try:
        dtype_str, shape, off, nbytes, encoding = spec
        dtype = _dtype(dtype_str)
        shape = [int(n) for n in shape]
    except (TypeError, ValueError) as exc:
        raise CodecError(f"array {name!r}: bad description {spec!r}") from exc
    if dtype.hasobject or type(off) is not int or type(nbytes) is not int:
        raise CodecError(f"array {name!r}: bad description {spec!r}")
    if off < 0 or nbytes < 0 or off + nbytes > room:
        raise CodecError(
            f"array {name!r} at {off}+{nbytes} bytes points outside its {room} bytes of data"
        )
    if encoding == "raw" and (
        min(shape, default=0) < 0 or math.prod(shape) * dtype.itemsize != nbytes
    ):
        raise CodecError(f"array {name!r}: shape {shape} of {dtype} is not {nbytes} bytes")
    return dtype, shape, off, nbytes, str(encoding)


def decode(payload: bytes | bytearray | memoryview) -> tuple[Message | None, dict[str, Any]]:
    """Parse a payload; returns (message, header). Control markers give (None, header).
    Arrays in another process's shared memory are copied out (`runtime.shm.copy_body`)."""
    header, body = parse(payload)
    if header.get("type") is None:
        return None, header
    if "shm" in header:
        from rvdslam.runtime.shm import copy_body

        return build(header, copy_body(header["shm"])), header
    return build(header, body), header
