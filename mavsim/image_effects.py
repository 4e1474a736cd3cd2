"""Optional camera imperfections (noise, blur, exposure, latency), all off by default.

Every random draw comes from the Generator handed in, so a seeded run reproduces its frames
byte for byte.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from mavkit.errors import ConfigError

__all__ = ["ImageEffectsConfig", "ImageEffects", "FrameDelay"]

# Limits (docs/WORLD.md, "Limits"), in 8-bit grey levels and pixels: noise sigma at most 255 and
# brightness offsets within +-255 (beyond, every pixel saturates); contrast gains at most 10;
# blurs at most 1000 px (wider than any frame mavland renders: 84 px for the policy, 640 px for
# the controllers, which scale an 84 px config by their pixel ratio; the kernel cost grows with
# its area); a latency of at most 100 frames (10 s at 10 Hz; one copy per frame is held, and
# 1e9 frames would fill the memory before the first step).
MAX_NOISE_SIGMA = 255.0
MAX_BLUR_PX = 1000.0
MAX_BRIGHTNESS_OFFSET = 255.0
MAX_CONTRAST_GAIN = 10.0
MAX_LATENCY_FRAMES = 100


def _range(name: str, value: object, neutral: float) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected (low, high), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ConfigError(f"{name}: got {value!r}; need finite low <= high (use ({neutral}, {neutral}) for off)")
    return (lo, hi)


@dataclass(frozen=True)
class ImageEffectsConfig:
    """Sensor noise sigma and brightness offsets are in 8-bit grey levels; blurs in pixels.

    ``motion_blur_angle_deg`` None draws a fresh blur direction per frame.
    """

    noise_sigma: float = 0.0
    motion_blur_px: float = 0.0
    motion_blur_angle_deg: float | None = None
    defocus_radius_px: float = 0.0
    brightness_offset_range: tuple[float, float] = (0.0, 0.0)
    contrast_gain_range: tuple[float, float] = (1.0, 1.0)
    latency_frames: int = 0

    def __post_init__(self) -> None:
        for name, hi in (("noise_sigma", MAX_NOISE_SIGMA), ("motion_blur_px", MAX_BLUR_PX), ("defocus_radius_px", MAX_BLUR_PX)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or not 0 <= v <= hi:
                raise ConfigError(f"image_effects.{name}: got {v!r}; must be a finite number in [0, {hi:g}] (0 = off)")
        b = _range("image_effects.brightness_offset_range", self.brightness_offset_range, 0.0)
        if b[0] < -MAX_BRIGHTNESS_OFFSET or b[1] > MAX_BRIGHTNESS_OFFSET:
            raise ConfigError(f"image_effects.brightness_offset_range: got {b!r}; offsets must be in "
                              f"[-{MAX_BRIGHTNESS_OFFSET:g}, {MAX_BRIGHTNESS_OFFSET:g}] grey levels")
        object.__setattr__(self, "brightness_offset_range", b)
        g = _range("image_effects.contrast_gain_range", self.contrast_gain_range, 1.0)
        if g[0] < 0 or g[1] > MAX_CONTRAST_GAIN:
            raise ConfigError(f"image_effects.contrast_gain_range: got {g!r}; gains must be in [0, {MAX_CONTRAST_GAIN:g}]")
        object.__setattr__(self, "contrast_gain_range", g)
        lat = self.latency_frames
        if isinstance(lat, bool) or not isinstance(lat, (int, np.integer)) or not 0 <= lat <= MAX_LATENCY_FRAMES:
            raise ConfigError(f"image_effects.latency_frames: got {lat!r}; must be an integer in 0..{MAX_LATENCY_FRAMES}")


class FrameDelay:
    """Ring buffer returning the frame pushed ``n`` calls ago (the first frame until filled)."""

    def __init__(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"FrameDelay n must be >= 0, got {n}")
        self.n = int(n)
        self._buf: deque[np.ndarray] = deque(maxlen=self.n + 1)

    def reset(self) -> None:
        self._buf.clear()

    def push(self, frame: np.ndarray) -> np.ndarray:
        if self.n == 0:
            return frame
        if not self._buf:
            for _ in range(self.n):
                self._buf.append(frame.copy())
        self._buf.append(frame.copy())
        return self._buf[0]


def _line_kernel(length: float, angle_rad: float) -> np.ndarray:
    k = int(math.ceil(length)) | 1
    ker = np.zeros((k, k), np.float32)
    c = (k - 1) / 2.0
    dx, dy = math.cos(angle_rad) * (length - 1) / 2.0, math.sin(angle_rad) * (length - 1) / 2.0
    cv2.line(ker, (int(round((c - dx) * 16)), int(round((c - dy) * 16))),
             (int(round((c + dx) * 16)), int(round((c + dy) * 16))), 1.0, 1, cv2.LINE_AA, shift=4)
    s = float(ker.sum())
    if s <= 0:
        ker[int(c), int(c)] = 1.0
        s = 1.0
    return ker / s


def _disk_kernel(radius: float) -> np.ndarray:
    r = int(math.ceil(radius))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    ker = np.clip(radius + 0.5 - np.sqrt(xx * xx + yy * yy), 0.0, 1.0).astype(np.float32)
    return ker / float(ker.sum())


class ImageEffects:
    """Applies the configured effects in sensor order: optics blur, exposure, noise, latency."""

    def __init__(self, config: ImageEffectsConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.delay = FrameDelay(config.latency_frames)
        self._defocus = _disk_kernel(config.defocus_radius_px) if config.defocus_radius_px > 0 else None
        self._motion = (
            _line_kernel(config.motion_blur_px, math.radians(config.motion_blur_angle_deg))
            if config.motion_blur_px > 1 and config.motion_blur_angle_deg is not None
            else None
        )

    def reset(self) -> None:
        self.delay.reset()

    def apply(self, img: np.ndarray) -> np.ndarray:
        """Returns a new uint8 image of the same shape (the input is never modified)."""
        cfg = self.config
        out = img
        if self._defocus is not None:
            out = cv2.filter2D(out, -1, self._defocus, borderType=cv2.BORDER_REFLECT)
        if cfg.motion_blur_px > 1:
            ker = self._motion
            if ker is None:
                ker = _line_kernel(cfg.motion_blur_px, float(self.rng.uniform(0.0, math.pi)))
            out = cv2.filter2D(out, -1, ker, borderType=cv2.BORDER_REFLECT)
        gain_lo, gain_hi = cfg.contrast_gain_range
        off_lo, off_hi = cfg.brightness_offset_range
        noisy = cfg.noise_sigma > 0
        if (gain_lo, gain_hi) != (1.0, 1.0) or (off_lo, off_hi) != (0.0, 0.0) or noisy:
            f = out.astype(np.float32)
            if (gain_lo, gain_hi) != (1.0, 1.0) or (off_lo, off_hi) != (0.0, 0.0):
                gain = float(self.rng.uniform(gain_lo, gain_hi))
                off = float(self.rng.uniform(off_lo, off_hi))
                f = (f - 127.5) * gain + (127.5 + off)
            if noisy:
                f += self.rng.normal(0.0, cfg.noise_sigma, f.shape).astype(np.float32)
            out = np.clip(f + 0.5, 0, 255).astype(np.uint8)
        if out is img:
            out = img.copy()
        return self.delay.push(out)
