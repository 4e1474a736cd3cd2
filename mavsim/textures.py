"""Procedural ground textures (RGB uint8), deterministic from a seed.

Feature sizes are given in metres so a texture looks the same at any ``px_per_m``; every random
draw comes from one ``numpy.random.Generator`` seeded by the caller, and the only other steps
(cv2.resize, arithmetic) are deterministic, so the same seed always gives the same bytes.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["make_ground_texture", "photo_ground_texture", "value_noise"]


def value_noise(rng: np.random.Generator, n_px: int, px_per_m: float, feature_m: float) -> np.ndarray:
    """Smooth random field in [-1, 1] with blobs about ``feature_m`` across (float32, n x n)."""
    cells = max(2, int(np.ceil(n_px / max(px_per_m * feature_m, 1.0))) + 1)
    grid = rng.uniform(-1.0, 1.0, (cells, cells)).astype(np.float32)
    return cv2.resize(grid, (n_px, n_px), interpolation=cv2.INTER_CUBIC)


def _fractal(rng: np.random.Generator, n: int, ppm: float, features_m: list[float], decay: float) -> np.ndarray:
    out = np.zeros((n, n), np.float32)
    total = 0.0
    for f in features_m:
        a = f**decay
        out += a * value_noise(rng, n, ppm, f)
        total += a
    return out / total


def _colourise(field: np.ndarray, dark: tuple[float, float, float], light: tuple[float, float, float]) -> np.ndarray:
    t = np.clip(0.5 + 0.9 * field, 0.0, 1.0)[..., None]
    d = np.asarray(dark, np.float32)
    lt = np.asarray(light, np.float32)
    return d + t * (lt - d)


def _noise(rng: np.random.Generator, n: int, ppm: float) -> np.ndarray:
    f = _fractal(rng, n, ppm, [4.0, 2.0, 1.0, 0.5, 0.25, 0.12, 0.06, 0.03], 0.6)
    img = _colourise(f, (70, 62, 50), (170, 160, 135))
    tint = value_noise(rng, n, ppm, 3.0)[..., None] * np.array([12, 6, -10], np.float32)
    return img + tint


def _grass(rng: np.random.Generator, n: int, ppm: float) -> np.ndarray:
    f = _fractal(rng, n, ppm, [3.0, 1.0, 0.3, 0.1, 0.04], 0.5)
    img = _colourise(f, (38, 70, 25), (110, 150, 60))
    # Blades: fine noise stretched along a direction, added as brightness streaks.
    fine = rng.uniform(-1.0, 1.0, (max(2, int(n / max(ppm * 0.04, 1.0))), max(2, int(n / max(ppm * 0.01, 1.0)))))
    blades = cv2.resize(fine.astype(np.float32), (n, n), interpolation=cv2.INTER_LINEAR)
    return img + 22.0 * blades[..., None]


def _asphalt(rng: np.random.Generator, n: int, ppm: float) -> np.ndarray:
    stains = _fractal(rng, n, ppm, [4.0, 1.5, 0.5], 0.7)
    img = _colourise(stains, (62, 62, 64), (98, 97, 96))
    grit = rng.normal(0.0, 1.0, (n, n)).astype(np.float32)
    grit = cv2.GaussianBlur(grit, (0, 0), max(0.4, 0.004 * ppm))
    grit /= max(float(grit.std()), 1e-6)
    return img + 14.0 * grit[..., None]


def _checker(rng: np.random.Generator, n: int, ppm: float, square_m: float = 0.5) -> np.ndarray:
    cells = int(np.ceil(n / (ppm * square_m))) + 1
    idx = (np.arange(n) / (ppm * square_m)).astype(np.int64)
    parity = (idx[:, None] + idx[None, :]) % 2
    base = np.where(parity[..., None] == 1, np.float32(175), np.float32(70)).astype(np.float32)
    jitter = rng.uniform(-18.0, 18.0, (cells, cells, 3)).astype(np.float32)
    return base + jitter[idx[:, None], idx[None, :]]


def _tiles(rng: np.random.Generator, n: int, ppm: float, tile_m: float = 0.6, grout_m: float = 0.02) -> np.ndarray:
    coord = np.arange(n) / (ppm * tile_m)
    idx = coord.astype(np.int64)
    frac = (coord - idx) * tile_m
    cells = int(idx.max()) + 1
    shade = rng.uniform(120.0, 190.0, (cells, cells)).astype(np.float32)
    hue = rng.uniform(-10.0, 10.0, (cells, cells, 3)).astype(np.float32)
    img = shade[idx[:, None], idx[None, :]][..., None] + hue[idx[:, None], idx[None, :]]
    grout = (frac < grout_m)[:, None] | (frac < grout_m)[None, :]
    img[grout] = (80.0, 78.0, 75.0)
    return img + 8.0 * value_noise(rng, n, ppm, 0.15)[..., None]


def make_ground_texture(name: str, n_px: int, px_per_m: float, seed: int) -> np.ndarray:
    """Square RGB uint8 texture ``n_px`` wide; row 0 is the north edge, column 0 the west edge."""
    rng = np.random.default_rng(seed)
    if name == "plain":
        img = np.full((n_px, n_px, 3), 128.0, np.float32)
    elif name == "noise":
        img = _noise(rng, n_px, px_per_m)
    elif name == "grass":
        img = _grass(rng, n_px, px_per_m)
    elif name == "asphalt":
        img = _asphalt(rng, n_px, px_per_m)
    elif name == "checker":
        img = _checker(rng, n_px, px_per_m)
    elif name == "tiles":
        img = _tiles(rng, n_px, px_per_m)
    else:
        raise ValueError(f"unknown ground texture {name!r}")
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def photo_ground_texture(path: str, n_px: int, px_per_m: float, span_m: float) -> np.ndarray:
    """Square RGB uint8 texture ``n_px`` wide tiled with an image (row 0 north, column 0 west): the image
    resized (INTER_AREA down, INTER_CUBIC up) so one side spans ``span_m`` metres, then repeated. A non-square
    image keeps its aspect: its width spans ``span_m``."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"ground image {path}: OpenCV cannot read it")
    h, w = img.shape[:2]
    tw = max(2, int(round(span_m * px_per_m)))
    th = max(2, int(round(tw * h / w)))
    interp = cv2.INTER_AREA if tw < w else cv2.INTER_CUBIC
    tile = cv2.cvtColor(cv2.resize(img, (tw, th), interpolation=interp), cv2.COLOR_BGR2RGB)
    reps = (n_px // th + 1, n_px // tw + 1, 1)
    return np.ascontiguousarray(np.tile(tile, reps)[:n_px, :n_px])
