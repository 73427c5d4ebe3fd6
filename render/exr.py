"""A small reader for the uncompressed OpenEXR files that Blender writes for render passes.

Blender 5.0 writes its multilayer EXR as a multi-part file, one part per pass
(``ViewLayer.Combined``, ``ViewLayer.Depth``...). Reading it needs no OpenEXR package when the
file is uncompressed (``exr_codec = 'NONE'``): headers, an offset table per part, then one
scanline per chunk with the channels stored one after the other in the header's (alphabetical)
order. Only what Blender produces with that codec is supported; anything else raises
``ValueError`` naming the file.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_MAGIC = 20000630
_PIXEL_TYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
_MULTIPART = 0x1000
_TILED = 0x200


def _read_header(buf: bytes, pos: int, path: Path) -> tuple[dict, int]:
    attrs: dict = {}
    while buf[pos] != 0:
        end = buf.index(b"\0", pos)
        name = buf[pos:end].decode()
        pos = end + 1
        end = buf.index(b"\0", pos)
        kind = buf[pos:end].decode()
        pos = end + 1
        (size,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        value = buf[pos:pos + size]
        pos += size
        if kind == "chlist":
            chans, q = [], 0
            while value[q] != 0:
                end = value.index(b"\0", q)
                cname = value[q:end].decode()
                q = end + 1
                pixel_type, _, _, xs, ys = struct.unpack_from("<iB3sii", value, q)
                q += 16
                if (xs, ys) != (1, 1):
                    raise ValueError(f"{path}: channel {cname} is subsampled; not supported")
                chans.append((cname, _PIXEL_TYPES[pixel_type]))
            attrs[name] = chans
        elif kind == "box2i":
            attrs[name] = struct.unpack("<4i", value)
        elif kind == "compression":
            attrs[name] = value[0]
        elif kind == "string":
            attrs[name] = value.decode(errors="replace")
        else:
            attrs[name] = value
    return attrs, pos + 1


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """All channels of an uncompressed scanline (multi-part) EXR file.

    Returns:
        channel name (e.g. ``ViewLayer.Depth.Z``) -> (H, W) float32 array, top row first.
    """
    path = Path(path)
    buf = path.read_bytes()
    if len(buf) < 8 or struct.unpack_from("<i", buf, 0)[0] != _MAGIC:
        raise ValueError(f"{path}: not an OpenEXR file")
    (version,) = struct.unpack_from("<i", buf, 4)
    if version & _TILED:
        raise ValueError(f"{path}: tiled EXR; only scanline files are supported")
    pos = 8
    headers = []
    if version & _MULTIPART:
        while buf[pos] != 0:
            header, pos = _read_header(buf, pos, path)
            headers.append(header)
        pos += 1
    else:
        header, pos = _read_header(buf, pos, path)
        headers.append(header)
    # Offset tables, one per part: one uint64 per chunk (= scanline without compression).
    tables = []
    for header in headers:
        if header.get("compression", 0) != 0:
            raise ValueError(f"{path}: compressed EXR (code {header.get('compression')}); "
                             "render with image_settings.exr_codec = 'NONE'")
        x0, y0, x1, y1 = header["dataWindow"]
        n = y1 - y0 + 1
        tables.append(np.frombuffer(buf, "<u8", n, pos))
        pos += 8 * n
    out: dict[str, np.ndarray] = {}
    for part, (header, table) in enumerate(zip(headers, tables)):
        x0, y0, x1, y1 = header["dataWindow"]
        w, h = x1 - x0 + 1, y1 - y0 + 1
        chans = header["channels"]
        planes = {name: np.empty((h, w), np.float32) for name, _ in chans}
        skip = 4 if version & _MULTIPART else 0  # the part number before each chunk
        for offset in table:
            p = int(offset) + skip
            y, _size = struct.unpack_from("<ii", buf, p)
            p += 8
            row = y - y0
            for name, dt in chans:
                planes[name][row] = np.frombuffer(buf, dt, w, p)
                p += w * dt.itemsize
        out.update(planes)
    return out
