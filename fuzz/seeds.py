#!/usr/bin/env python3
"""Writes small valid seed inputs for the fuzz targets into fuzz/corpus/.

Run from anywhere: python3 fuzz/seeds.py. The corpus is git-ignored; the
fuzz runs in docs/fuzzing.md start from these seeds.
"""

import json
import os
import struct
import zlib

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus")


def put(target, name, data):
    d = os.path.join(ROOT, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def attr(name, ty, value):
    return name.encode() + b"\0" + ty.encode() + b"\0" + struct.pack("<i", len(value)) + value


def zip_chunk(raw):
    """OpenEXR ZIP: bytes split even/odd, then a delta predictor, then zlib."""
    t = raw[0::2] + raw[1::2]
    out = bytearray(t)
    for i in range(1, len(t)):
        out[i] = (t[i] - t[i - 1] + 384) & 0xFF
    return zlib.compress(bytes(out))


def exr(width, height, pixel_type, compression):
    """R, G, B channels (1 HALF, 2 FLOAT); compression 0 none, 2 ZIPS."""
    size = 2 if pixel_type == 1 else 4
    names = ["B", "G", "R"]
    chlist = b"".join(
        n.encode() + b"\0" + struct.pack("<i", pixel_type) + b"\0\0\0\0" + struct.pack("<ii", 1, 1)
        for n in names
    ) + b"\0"
    window = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    header = struct.pack("<II", 20000630, 2)
    header += attr("channels", "chlist", chlist)
    header += attr("compression", "compression", bytes([compression]))
    header += attr("dataWindow", "box2i", window)
    header += attr("displayWindow", "box2i", window)
    header += attr("lineOrder", "lineOrder", b"\0")
    header += attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
    header += attr("screenWindowCenter", "v2f", struct.pack("<ff", 0, 0))
    header += attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
    header += b"\0"
    chunks = []
    for y in range(height):
        raw = b""
        for c, _ in enumerate(names):
            for x in range(width):
                v = 0.25 * (x + 1) + y + c
                raw += struct.pack("<e" if size == 2 else "<f", v)
        data = zip_chunk(raw) if compression == 2 else raw
        if len(data) >= len(raw):
            data = raw
        chunks.append(struct.pack("<ii", y, len(data)) + data)
    table_end = len(header) + 8 * height
    offsets, at = b"", table_end
    for c in chunks:
        offsets += struct.pack("<Q", at)
        at += len(c)
    return header + offsets + b"".join(chunks)


def hdr(width, height, rle):
    out = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {height} +X {width}\n".encode()
    for y in range(height):
        px = [(16 * x % 256, 100 + y, 50, 128 + (x % 3)) for x in range(width)]
        if rle:
            out += bytes([2, 2, width >> 8, width & 0xFF])
            for c in range(4):
                values = [p[c] for p in px]
                if len(set(values)) == 1:
                    out += bytes([128 + width, values[0]])
                else:
                    out += bytes([width]) + bytes(values)
        else:
            out += b"".join(bytes(p) for p in px)
    return out


def main():
    put("exr", "half-none.exr", exr(4, 3, 1, 0))
    put("exr", "float-none.exr", exr(3, 2, 2, 0))
    put("exr", "float-zips.exr", exr(8, 4, 2, 2))
    put("hdr", "flat.hdr", hdr(4, 2, False))
    put("hdr", "rle.hdr", hdr(16, 2, True))
    steps = [
        {"frame": 0, "t_ns": 0, "pattern": 0, "cameras": {"0": "ok", "2": "missing"}},
        {"frame": 1, "t_ns": 11111111, "pattern": 3, "cameras": {"0": "mismatch"}},
    ]
    put("take_journal", "steps.jsonl", "".join(json.dumps(s) + "\n" for s in steps).encode())
    events = [
        {"t_ns": 5, "frame": 1, "event": "segment_start", "name": "warmup"},
        {"t_ns": 9, "frame": None, "event": "fault", "device": "cam2", "code": "timeout", "message": "x"},
        {"t_ns": 12, "event": "lights_off", "latency_us": 800, "confirmed": True},
    ]
    put("take_journal", "events.jsonl", "".join(json.dumps(e) + "\n" for e in events).encode())
    record = struct.pack("<QQQI", 7, 8, 77_777_777, 7) + bytes([1, 0, 0, 0])
    put("take_index", "ok-record", struct.pack("<Q", 7) + record)
    put("take_index", "short-read", struct.pack("<Q", 9) + record[:10])


if __name__ == "__main__":
    main()
