#!/usr/bin/env python3
"""Reads a lightstage Goliath export the way Goliath's loader does.

Standard library only (no numpy, no torch, no PIL), so CI can run it.
It follows the reading side of facebookresearch/goliath
(ca_body/utils/dataloader.py), written independently:

- camera_calibration.json["KRT"]: K is read transposed (np.array(K).T)
  and T transposed then cut to 3x4 (np.array(T).T[:3, :4]);
  campos = R^T (-t).
- frame_splits_list.csv: the `frame` column where `split` is train/test.
- lights/light_pattern_per_frame.json: [[frame, pattern], ...] as a dict.
- lights/light_pattern_metadata.json: light_patterns[pattern] (by list
  position) -> light_index_durations as integers; positions are
  light_positions[index]; intensity = duration / 5555.0 (hard-coded).
- image/cam{ID}.zip: entry cam{ID}/{frame:06d}.{ext}.

PNG entries are decoded here with zlib (all five filter types) so the
pixel values are checked independently of the Rust encoder.

Usage: goliath_read.py EXPORT_DIR > report.json
"""

import csv
import json
import struct
import sys
import zipfile
import zlib
from pathlib import Path

GOLIATH_DIVISOR = 5555.0


def transpose(m):
    return [list(row) for row in zip(*m)]


def paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


def decode_png(data):
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, ihdr = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        if zlib.crc32(kind + body) != crc:
            raise ValueError(f"bad CRC in chunk {kind!r}")
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            break
        pos += 12 + length
    width, height, depth, colour, _, _, interlace = ihdr
    if interlace != 0:
        raise ValueError("interlaced PNG")
    channels = {0: 1, 2: 3}[colour]
    sample_bytes = depth // 8
    bpp = channels * sample_bytes
    stride = width * bpp
    raw = zlib.decompress(idat)
    rows, prev = [], bytearray(stride)
    for y in range(height):
        ftype = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ftype == 1:
                line[i] = (line[i] + a) & 0xFF
            elif ftype == 2:
                line[i] = (line[i] + b) & 0xFF
            elif ftype == 3:
                line[i] = (line[i] + (a + b) // 2) & 0xFF
            elif ftype == 4:
                line[i] = (line[i] + paeth(a, b, c)) & 0xFF
            elif ftype != 0:
                raise ValueError(f"filter type {ftype}")
        rows.append(bytes(line))
        prev = line
    samples = []
    for line in rows:
        if sample_bytes == 1:
            samples.extend(line)
        else:
            samples.extend(struct.unpack(f">{len(line) // 2}H", line))
    pixels = [samples[i : i + channels] for i in range(0, len(samples), channels)]
    return {"width": width, "height": height, "bit_depth": depth, "channels": channels, "pixels": pixels}


def main(root):
    root = Path(root)
    report = {}

    with open(root / "camera_calibration.json") as f:
        krt = {str(c["cameraId"]): c for c in json.load(f)["KRT"]}
    cams = {}
    for cid, c in krt.items():
        K = transpose(c["K"])
        Rt = [row[:4] for row in transpose(c["T"])[:3]]
        R = [row[:3] for row in Rt]
        t = [row[3] for row in Rt]
        campos = [-sum(R[i][j] * t[i] for i in range(3)) for j in range(3)]
        cams[cid] = {"K": K, "Rt": Rt, "campos": campos, "width": c["width"], "height": c["height"]}
    report["cameras"] = cams

    with open(root / "frame_splits_list.csv") as f:
        rows = list(csv.DictReader(f))
    report["splits"] = {
        split: [int(r["frame"]) for r in rows if r["split"] == split] for split in ("train", "test")
    }

    with open(root / "lights" / "light_pattern_per_frame.json") as f:
        per_frame = json.load(f)
    pattern_of = {fr[0]: fr[1] for fr in per_frame}
    report["fully_lit"] = sorted(fr for fr, idx in pattern_of.items() if idx == 0)
    with open(root / "lights" / "light_pattern_metadata.json") as f:
        meta = json.load(f)
    positions = meta["light_positions"]
    lights = {}
    for frame, idx in sorted(pattern_of.items()):
        info = meta["light_patterns"][idx]["light_index_durations"]
        if any(not isinstance(d, int) for pair in info for d in pair):
            raise ValueError("durations must be integers (torch.IntTensor)")
        lights[str(frame)] = [
            {"position": positions[i], "intensity": d / GOLIATH_DIVISOR} for i, d in info
        ]
    report["lights"] = lights

    with open(root / "lights" / "fully_lit_neighbors.csv") as f:
        report["neighbors"] = [
            [int(r["frame"]), int(r["prev_fully_lit"]), int(r["next_fully_lit"]), float(r["t"])]
            for r in csv.DictReader(f)
        ]
    with open(root / "frame_segments_list.csv") as f:
        segs = {}
        for r in csv.DictReader(f):
            segs.setdefault(r["segment_name"], []).append(int(r["frame"]))
        report["segments"] = segs
    with open(root / "missing_frames.csv") as f:
        report["missing"] = [[int(r["frame"]), int(r["camera"]), r["reason"]] for r in csv.DictReader(f)]

    images = {}
    for cid in cams:
        path = root / "image" / f"cam{cid}.zip"
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                raise ValueError(f"{path}: CRC error in {bad}")
            entries = {}
            for info in zf.infolist():
                if info.compress_type != zipfile.ZIP_STORED:
                    raise ValueError(f"{info.filename} is compressed")
                data = zf.read(info.filename)
                entry = {"bytes": len(data)}
                if info.filename.endswith(".png"):
                    png = decode_png(data)
                    entry.update({k: png[k] for k in ("width", "height", "bit_depth", "channels")})
                    entry["pixels"] = png["pixels"]
                elif info.filename.endswith(".exr"):
                    entry["magic_ok"] = data[:4] == b"\x76\x2f\x31\x01"
                entries[info.filename] = entry
            # Exactly how the loader opens one frame.
            for frame in pattern_of:
                name = f"cam{cid}/{frame:06d}.png"
                if name in entries:
                    with zf.open(name, "r") as fh:
                        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        images[cid] = entries
    report["images"] = images
    with open(root / "capture_meta.json") as f:
        report["capture_meta"] = json.load(f)
    json.dump(report, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
