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
from mavkit.schema import check_fields, dotted_error, integer, number, span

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


@dataclass(frozen=True)
class ImageEffectsConfig:
    """Sensor noise sigma and brightness offsets are in 8-bit grey levels; blurs in pixels.

    ``motion_blur_angle_deg`` None draws a fresh blur direction per frame.
    """

    noise_sigma: float = number(0.0, 0.0, MAX_NOISE_SIGMA, note="(0 = off)")
    motion_blur_px: float = number(0.0, 0.0, MAX_BLUR_PX, note="(0 = off)")
    motion_blur_angle_deg: float | None = number(None, optional=True)
    defocus_radius_px: float = number(0.0, 0.0, MAX_BLUR_PX, note="(0 = off)")
    brightness_offset_range: tuple[float, float] = span((0.0, 0.0), -MAX_BRIGHTNESS_OFFSET, MAX_BRIGHTNESS_OFFSET,
                                                        shape="[low, high] grey levels ([0, 0] = off)")
    contrast_gain_range: tuple[float, float] = span((1.0, 1.0), 0.0, MAX_CONTRAST_GAIN, shape="[low, high] ([1, 1] = off)")
    latency_frames: int = integer(0, 0, MAX_LATENCY_FRAMES)

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("image_effects", ConfigError))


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
