"""Radiance HDR fixtures written and decoded by an independent
implementation, OpenCV (`pip install opencv-python-headless`).

Writes `sky_rle.hdr` (run-length encoded scanlines) and `sky_flat.hdr`
(uncompressed), and `expected.json` with OpenCV's own decoding of them, in
RGB order. Run from this folder: `python3 make_fixtures.py`.
"""
import json

import cv2
import numpy as np

h, w = 6, 40
y, x = np.mgrid[0:h, 0:w].astype(np.float32)
rgb = np.stack([0.2 + 0.01 * x, 0.5 + 0.1 * y, np.full_like(x, 0.8)], axis=-1)
rgb[:, 30:36] = 0.25  # a flat stretch, so RLE has runs to encode
rgb[2, 5] = [1.0e6, 9.0e5, 8.0e5]  # a sun
rgb[4, 7] = [0.0, 0.0, 0.0]
rgb[1, 1] = [1.0e-4, 2.0e-4, 3.0e-4]
bgr = np.ascontiguousarray(rgb[..., ::-1])
cv2.imwrite("sky_rle.hdr", bgr, [cv2.IMWRITE_HDR_COMPRESSION, cv2.IMWRITE_HDR_COMPRESSION_RLE])
cv2.imwrite("sky_flat.hdr", bgr, [cv2.IMWRITE_HDR_COMPRESSION, cv2.IMWRITE_HDR_COMPRESSION_NONE])
out = {"provenance": f"OpenCV {cv2.__version__}; make_fixtures.py", "height": h, "width": w}
for name in ("sky_rle.hdr", "sky_flat.hdr"):
    back = cv2.imread(name, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)[..., ::-1]
    out[name] = back.astype(np.float64).ravel().tolist()
with open("expected.json", "w") as f:
    json.dump(out, f)
print({k: (len(v) if isinstance(v, list) else v) for k, v in out.items()})
