"""Make the ground images that ship (`mavsim/grounds/*.png`): generated here, so they are the project's own
(MIT, like the code), not photographs. Each is 512 x 512 px, seamless (it tiles), and meant to span 4 m
(`[ground] image = "NAME"`, `image_span_m = 4`): 128 px/m, the world's ground resolution. They differ on
purpose from the procedural training textures (`mavsim.textures`): other structures, colours and scales.

    .venv/bin/python -m tools.make_grounds     # rewrites mavsim/grounds/*.png (deterministic: fixed seeds)
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

N = 512
OUT = Path(__file__).resolve().parents[1] / "mavsim" / "grounds"


def periodic_noise(rng: np.random.Generator, scale_px: float, power: float = 2.0) -> np.ndarray:
    """Seamless noise in [-1, 1]: white noise shaped in the Fourier domain (so it wraps at the edges)."""
    f = np.fft.fftfreq(N)
    fx, fy = np.meshgrid(f, f)
    r = np.hypot(fx, fy) * scale_px
    amp = 1.0 / (1.0 + r**power)
    amp[0, 0] = 0.0
    spec = (rng.standard_normal((N, N)) + 1j * rng.standard_normal((N, N))) * amp
    img = np.real(np.fft.ifft2(spec))
    return img / (np.abs(img).max() + 1e-9)


def gravel(rng: np.random.Generator) -> np.ndarray:
    """Pebbles (a periodic Voronoi of ~4 cm stones), each its own grey-brown, shaded, with dark gaps."""
    k = 900
    pts = rng.uniform(0, N, (k, 2))
    tiled = np.concatenate([pts + [dx, dy] for dx in (-N, 0, N) for dy in (-N, 0, N)])
    yy, xx = np.mgrid[0:N, 0:N].astype(np.float32)
    best = np.full((N, N), np.inf, np.float32)
    second = np.full((N, N), np.inf, np.float32)
    owner = np.zeros((N, N), np.int32)
    for i, (px, py) in enumerate(tiled):
        d = (xx - px) ** 2 + (yy - py) ** 2
        closer = d < best
        second = np.where(closer, best, np.minimum(second, d))
        owner = np.where(closer, i % k, owner)
        best = np.where(closer, d, best)
    edge = np.sqrt(second) - np.sqrt(best)
    tone = rng.uniform(0.55, 1.0, k)[owner]
    hue = rng.uniform(-1, 1, k)[owner]
    base = np.stack([150 + 25 * hue, 140 + 10 * hue, 122 - 15 * hue], -1) * tone[..., None]
    shade = np.clip(edge / 6.0, 0, 1)[..., None]
    img = base * (0.35 + 0.65 * shade) + 18 * periodic_noise(rng, 3.0)[..., None]
    return img


def lawn_clover(rng: np.random.Generator) -> np.ndarray:
    """Lawn with clover patches and bare spots: low-frequency patches over fine blade noise."""
    patches = periodic_noise(rng, 60.0, 2.5)
    blades = periodic_noise(rng, 1.5, 1.0)
    bare = np.clip((periodic_noise(rng, 90.0, 3.0) - 0.45) * 4, 0, 1)[..., None]
    green = np.stack([70 + 25 * patches, 120 + 30 * patches, 50 + 10 * patches], -1) + 35 * blades[..., None]
    clover = np.clip((patches - 0.2) * 3, 0, 1)[..., None]
    green = green * (1 - clover) + np.stack([60 + 0 * patches, 135 + 20 * blades, 70 + 0 * patches], -1) * clover
    soil = np.stack([120 + 0 * patches, 100 + 0 * patches, 75 + 0 * patches], -1) + 20 * blades[..., None]
    return green * (1 - bare) + soil * bare


def pavers(rng: np.random.Generator) -> np.ndarray:
    """Basket-weave brick pavers (pairs of bricks, turned 90 deg cell by cell) in red-brown tones, mortar joints,
    weathering."""
    ppm = N / 4.0
    bw = int(0.2 * ppm)  # a 20 cm brick: 25 px
    img = np.zeros((N, N, 3), np.float32)
    mortar = np.array([150, 145, 135], np.float32)
    img[:] = mortar
    period = 2 * bw  # the pattern repeats every 2 bricks' length along each axis (N / period whole)
    period = N // (N // period)
    unit = period // 2
    for cy in range(-1, N // unit + 1):
        for cx in range(-1, N // unit + 1):
            horizontal = (cx + cy) % 2 == 0
            x0, y0 = cx * unit, cy * unit
            colour = np.array([150, 78, 58], np.float32) * rng.uniform(0.75, 1.1) + rng.uniform(-12, 12, 3)
            for k in range(2):  # two bricks per cell, laid the same way
                if horizontal:
                    box = (x0, y0 + k * unit // 2, x0 + unit, y0 + (k + 1) * unit // 2)
                else:
                    box = (x0 + k * unit // 2, y0, x0 + (k + 1) * unit // 2, y0 + unit)
                xa, ya, xb, yb = box
                for yy in range(ya + 1, yb - 1):
                    for xx in range(xa + 1, xb - 1):
                        img[yy % N, xx % N] = colour
    img += 22 * periodic_noise(rng, 8.0)[..., None] + 10 * periodic_noise(rng, 1.0)[..., None]
    return img


def wood_deck(rng: np.random.Generator) -> np.ndarray:
    """Deck planks (14 cm wide, running north-south) with grain, knots and dark gaps."""
    ppm = N / 4.0
    plank = N // int(round(4.0 / 0.14))  # whole planks per image side (seamless)
    x = np.arange(N)
    idx = x // plank
    grain = periodic_noise(rng, 0.8, 1.0)
    stretched = cv2.resize(cv2.resize(grain, (N, N // 16)), (N, N))  # grain runs along the planks (north-south)
    tone = rng.uniform(0.8, 1.15, N // plank + 1)[idx][None, :]
    base = np.stack([160 * tone, 118 * tone, 80 * tone], -1) + 28 * stretched[..., None]
    gap = ((x % plank) < 2)[None, :, None]
    img = np.where(gap, np.array([45, 35, 28], np.float32), base)
    for _ in range(14):  # knots
        cx, cy = rng.uniform(0, N, 2)
        yy, xx = np.mgrid[0:N, 0:N]
        d = np.hypot(((xx - cx + N / 2) % N) - N / 2, (((yy - cy + N / 2) % N) - N / 2) / 2.2)
        img = img * (1 - 0.45 * np.exp(-(d / (0.012 * ppm)) ** 2))[..., None]
    return img


GROUNDS = {"gravel": (gravel, 101), "lawn_clover": (lawn_clover, 102), "pavers": (pavers, 103), "wood_deck": (wood_deck, 104)}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, (make, seed) in GROUNDS.items():
        img = np.clip(make(np.random.default_rng(seed)) + 0.5, 0, 255).astype(np.uint8)
        cv2.imwrite(str(OUT / f"{name}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(OUT / f"{name}.png", (OUT / f"{name}.png").stat().st_size, "bytes")


if __name__ == "__main__":
    main()
