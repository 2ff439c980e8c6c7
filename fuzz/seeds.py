#!/usr/bin/env python3
"""Writes seed inputs for the fuzz targets into fuzz/corpus/: small valid
files, and for the image readers hostile headers (below).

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


# Hostile EXR headers (issue 27, point 9): what the header check accepted
# before reads were bounded by the input. The check allowed pixel data up to
# the file's size times the codec's densest expansion, and the exr crate then
# sized the whole window before reading a chunk. Each file is at most 4096
# bytes (the runs' -max_len) and claims the largest window that allowed, in
# B, G, R HALF channels, over chunks that cannot decode to it; for DWAA,
# DWAB and HTJ2K that is 402 MB of f32 RGB, past the 64 MiB malloc limit.
COMPRESSIONS = {
    0: "none", 1: "rle", 2: "zips", 3: "zip", 4: "piz", 5: "pxr24",
    6: "b44", 7: "b44a", 8: "dwaa", 9: "dwab", 10: "htj2k256", 11: "htj2k32",
}
OLD_MAX_EXPANSION = {0: 1, 1: 64, 2: 1032, 3: 1032, 4: 454, 5: 1377, 6: 3, 7: 11}
LINES_PER_BLOCK = {0: 1, 1: 1, 2: 1, 3: 16, 5: 16, 9: 256, 10: 256}


def exr_header(width, height, compression):
    chlist = b"".join(
        n.encode() + b"\0" + struct.pack("<i", 1) + b"\0\0\0\0" + struct.pack("<ii", 1, 1)
        for n in ["B", "G", "R"]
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
    return header + b"\0"


def hostile_exr(width, height, compression, chunks):
    """chunks: "zero-table" (offsets of 0), "empty" (one empty chunk a
    block) or "garbage" (one chunk a block of 0xff, together as long as the
    old check asked; uncompressed, a byte short of its block)."""
    header = exr_header(width, height, compression)
    lines = LINES_PER_BLOCK.get(compression, 32)
    blocks = -(-height // lines)
    data = width * height * 6
    min_len = -(-data // OLD_MAX_EXPANSION.get(compression, 1032 * 64))
    out = bytearray(header)
    table = len(out)
    out += bytes(8 * blocks)
    for b in range(blocks):
        if chunks == "zero-table":
            break
        if chunks == "empty":
            size = 0
        elif compression == 0:
            size = min(lines, height - b * lines) * width * 6 - 1
        else:
            size = -(-min_len // blocks) + 1
        out[table + 8 * b:table + 8 * b + 8] = struct.pack("<Q", len(out))
        out += struct.pack("<ii", b * lines, size) + b"\xff" * size
    return bytes(out) + bytes(max(0, min_len - len(out)))


def largest_hostile_exr(compression, chunks, budget=4096):
    """The hostile file of the largest window (sides powers of two) that
    fits `budget` bytes."""
    best = None
    for wk in range(16):
        for hk in range(16):
            w, h = 1 << wk, 1 << hk
            if w * h > 1 << 28:
                continue
            # Cheap bound first: the old check's minimum alone.
            if w * h * 6 // OLD_MAX_EXPANSION.get(compression, 1032 * 64) > budget:
                continue
            blocks = -(-h // LINES_PER_BLOCK.get(compression, 32))
            if 8 * blocks > budget:
                continue
            if best is not None and (w * h, w) <= (best[0] * best[1], best[0]):
                continue
            if len(hostile_exr(w, h, compression, chunks)) <= budget:
                best = (w, h)
    return best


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
    for compression, name in COMPRESSIONS.items():
        for chunks in ["zero-table", "empty", "garbage"]:
            w, h = largest_hostile_exr(compression, chunks)
            put("exr", f"hostile-{name}-{chunks}-{w}x{h}.exr", hostile_exr(w, h, compression, chunks))
    put("hdr", "flat.hdr", hdr(4, 2, False))
    put("hdr", "rle.hdr", hdr(16, 2, True))
    # Hostile HDR: 32767 x 1 texels (393 KB of f32 RGB) in the 2076 bytes an
    # RLE scanline that wide takes at least, the header check's bound: zeros
    # (a flat scanline, cut short) or an RLE header then a literal of 0.
    prefix = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 32767\n"
    line = 4 + 4 * 2 * -(-32767 // 127)
    put("hdr", "hostile-zeros-32767x1.hdr", prefix + bytes(line))
    put("hdr", "hostile-bad-rle-32767x1.hdr", prefix + bytes([2, 2, 0x7F, 0xFF]) + bytes(line - 4))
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
