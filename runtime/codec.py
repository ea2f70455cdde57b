"""Wire format: a fixed prefix, a JSON header, then raw numpy buffers.

Layout: ``b"RVDM" | u16 version | u32 header length | header JSON | padding | buffers``.
The header names the message type, its scalar fields, and for every array its dtype, shape,
offset and encoding. Decoding maps arrays onto the payload with `np.frombuffer` (no copy);
optional per-link compression (`Compression`) stores depth images as PNG and colour images as
PNG or JPEG, or leaves colour out (`depth_only`).
"""

from __future__ import annotations

import dataclasses
import json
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


def _pad(n: int) -> int:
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


def _decompress(raw: memoryview, encoding: str) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CodecError(f"corrupt {encoding} buffer in message")
    return img[..., ::-1].copy() if img.ndim == 3 else img


def encode(
    msg: Message, meta: dict[str, Any] | None = None, compression: Compression | str = NONE
) -> bytes:
    """Serialise a message (plus runtime metadata such as capture time) to bytes;
    `compression` is a `Compression` or just a codec name."""
    c = Compression(compression) if isinstance(compression, str) else compression
    fields: dict[str, Any] = {}
    arrays: dict[str, list[Any]] = {}
    buffers: list[bytes | memoryview] = []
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
            pad = _pad(len(raw))
            if pad:
                buffers.append(b"\0" * pad)
            offset += len(raw) + pad
        else:
            fields[f.name] = value
    header = json.dumps(
        {"type": type(msg).__name__, "fields": fields, "arrays": arrays, "meta": meta or {}},
        separators=(",", ":"),
    ).encode()
    head = _PREFIX.pack(MAGIC, WIRE_VERSION, len(header)) + header
    head += b"\0" * _pad(len(head))
    return b"".join([head, *buffers])


def encode_control(kind: str, meta: dict[str, Any] | None = None) -> bytes:
    """A data-less control marker (for example end of stream) in the same framing."""
    header = json.dumps({"type": None, "control": kind, "meta": meta or {}}).encode()
    return _PREFIX.pack(MAGIC, WIRE_VERSION, len(header)) + header


def decode(payload: bytes | bytearray | memoryview) -> tuple[Message | None, dict[str, Any]]:
    """Parse a payload; returns (message, header). Control markers give (None, header)."""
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
    header = json.loads(bytes(view[start : start + hlen]))
    if header.get("type") is None:
        return None, header
    cls = Message.registry.get(header["type"])
    if cls is None:  # a type of a catalog nobody has imported yet in this process
        from rvdslam.runtime.registry import catalog

        catalog()
        cls = Message.registry.get(header["type"])
    if cls is None:
        raise CodecError(f"unknown message type {header['type']!r}")
    base = start + hlen
    base += _pad(base)
    values = dict(header["fields"])
    for name, (dtype, shape, off, nbytes, encoding) in header["arrays"].items():
        raw = view[base + off : base + off + nbytes]
        if encoding == "raw":
            arr = np.frombuffer(raw, dtype=np.dtype(dtype)) if nbytes else np.empty(0, dtype)
            values[name] = arr.reshape(shape)
        else:
            values[name] = _decompress(raw, encoding).reshape(shape)
    return cls(**values), header
