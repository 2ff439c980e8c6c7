"""Reference SSIM and MSE values for the dataset crate's metric tests.

Independent implementation: scikit-image's `structural_similarity` with
Wang et al. 2004's parameters (Gaussian window sigma 1.5, 11 taps via
truncate=3.5, K1 0.01, K2 0.03, population covariance). Run with
`python3 make_fixtures.py` from this folder; it rewrites `fixtures.json`.
Needs numpy and scikit-image (`pip install scikit-image`).
"""
import json

import numpy as np
import skimage
from skimage.metrics import mean_squared_error, structural_similarity


def pattern(h, w, c, seed):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = 0.5 + 0.3 * np.sin(x / 3.0 + seed) * np.cos(y / 4.0)
    img = np.stack([base * (0.8 + 0.1 * k) for k in range(c)], axis=-1)
    return np.clip(img + 0.05 * rng.standard_normal(img.shape), 0.0, 1.0)


def ssim(a, b, data_range):
    return float(structural_similarity(
        a, b, data_range=data_range, channel_axis=-1, gaussian_weights=True,
        sigma=1.5, truncate=3.5, use_sample_covariance=False, K1=0.01, K2=0.03))


cases = []
h, w, c = 24, 32, 3
ref = pattern(h, w, c, 1)
rng = np.random.default_rng(7)
variants = {
    "identical": ref.copy(),
    "noisy": np.clip(ref + 0.1 * rng.standard_normal(ref.shape), 0, 1),
    "brighter": np.clip(ref * 1.2 + 0.05, 0, 1),
    "other_pattern": pattern(h, w, c, 2),
    "constant": np.full(ref.shape, 0.5),
}
for name, other in variants.items():
    for data_range in (1.0, 2.0):
        cases.append({
            "name": f"{name}/range{data_range}",
            "data_range": data_range,
            "ssim": ssim(ref, other, data_range),
            "mse": float(mean_squared_error(ref, other)),
            "b": np.round(other, 6).ravel().tolist(),
        })
out = {
    "provenance": f"scikit-image {skimage.__version__}, numpy {np.__version__}; make_fixtures.py",
    "height": h, "width": w, "channels": c,
    "a": np.round(ref, 6).ravel().tolist(),
    "cases": cases,
}
# Values are computed on the rounded arrays that are stored.
a = np.array(out["a"]).reshape(h, w, c)
for case in cases:
    b = np.array(case["b"]).reshape(h, w, c)
    case["ssim"] = ssim(a, b, case["data_range"])
    case["mse"] = float(mean_squared_error(a, b))
with open("fixtures.json", "w") as f:
    json.dump(out, f)
print("\n".join(f'{c["name"]}: ssim {c["ssim"]:.6f} mse {c["mse"]:.6f}' for c in cases))
