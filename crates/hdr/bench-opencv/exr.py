"""Reads the float/half scanline OpenEXR files `hdr merge` writes (no
compression or ZIP/ZIPS), so grading needs no EXR package."""

import struct
import zlib

import numpy as np


def _header(buf):
    if buf[:4] != b"\x76\x2f\x31\x01":
        raise ValueError("not an OpenEXR file")
    pos = 8
    attrs = {}
    while buf[pos] != 0:
        end = buf.index(b"\0", pos)
        name = buf[pos:end].decode()
        pos = end + 1
        end = buf.index(b"\0", pos)
        kind = buf[pos:end].decode()
        pos = end + 1
        (size,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        attrs[name] = (kind, buf[pos:pos + size])
        pos += size
    return attrs, pos + 1


def _channels(raw):
    out, pos = [], 0
    while raw[pos] != 0:
        end = raw.index(b"\0", pos)
        name = raw[pos:end].decode()
        (ptype,) = struct.unpack_from("<i", raw, end + 1)
        out.append((name, ptype))
        pos = end + 1 + 16
    return out


def _unzip(data, expected):
    if len(data) == expected:
        return data
    # ZIP: deflate, then a byte predictor, then the two halves interleaved.
    a = _unpredict(np.frombuffer(zlib.decompress(data), np.uint8))
    half = (len(a) + 1) // 2
    out = np.empty(len(a), np.uint8)
    out[0::2] = a[:half]
    out[1::2] = a[half:]
    return out.tobytes()


def _unpredict(d):
    """Predictor: t[0] = d[0], t[i] = t[i-1] + d[i] - 128 (mod 256)."""
    d = d.astype(np.int64)
    d[1:] -= 128
    return (np.cumsum(d) % 256).astype(np.uint8)


def read(path):
    """(H x W x 3 float32 RGB, metadata strings)."""
    buf = open(path, "rb").read()
    attrs, pos = _header(buf)
    chans = _channels(attrs["channels"][1])
    comp = attrs["compression"][1][0]
    x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"][1])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    lines = {0: 1, 2: 1, 3: 16}[comp] if comp in (0, 2, 3) else None
    if lines is None:
        raise ValueError(f"{path}: compression {comp} not supported")
    nchunks = (h + lines - 1) // lines
    offsets = struct.unpack_from(f"<{nchunks}Q", buf, pos)
    size = {1: 2, 2: 4}
    row_bytes = sum(size[p] for _, p in chans) * w
    planes = {n: np.zeros((h, w), np.float32) for n, _ in chans}
    for off in offsets:
        y, n = struct.unpack_from("<ii", buf, off)
        data = buf[off + 8:off + 8 + n]
        rows = min(lines, y1 - y + 1)
        raw = data if comp == 0 else _unzip(data, rows * row_bytes)
        p = 0
        for r in range(rows):
            for name, ptype in chans:
                dt = np.float16 if ptype == 1 else np.float32
                k = size[ptype] * w
                planes[name][y - y0 + r] = np.frombuffer(raw[p:p + k], dt).astype(np.float32)
                p += k
    meta = {k: v[1].decode("latin1") for k, v in attrs.items() if v[0] == "string"}
    return np.stack([planes["R"], planes["G"], planes["B"]], -1), meta
