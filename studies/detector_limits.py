"""Where the ArUco detector breaks: detection rate of `aruco-pbvs`'s own detector against image-effect strength.

Single frames, not flights: `--poses` level poses per strength (seeded), heights uniform in
[0.7, 2.8] m (above the classical controller's final approach, where it must see the marker),
horizontal offset uniform in a disc that keeps the whole marker in the 60 deg view, yaw uniform.
Each frame is rendered at the detector's 640 px with the effect applied exactly as
`aruco-pbvs` applies it in an episode (strengths in the suites' 84 px units, blurs scaled to
640 px), then detected with `MarkerDetector`. The same poses serve every strength.

    python -m studies.detector_limits --out docs/results/detector_limits.json

JSON out: {"effects": {name: [{"strength": s, "config": {...}, "detected": k, "poses": n, "rate": k/n}, ...]}}.
The robust training distribution (configs/distributions/robust.toml) and the randomized-start
image suites (suites/randomized_image.toml) take their strong strengths from this table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict

import numpy as np

from mavland.baselines.aruco_pbvs import MarkerDetector, PBVSConfig, detector_camera, scale_effects
from mavsim.camera import CameraConfig, MarkerConfig
from mavsim.geometry import yaw_quat
from mavsim.image_effects import ImageEffects, ImageEffectsConfig
from mavsim.render import CameraRenderer, Scene
from mavsim.world import WorldConfig

POLICY_PX = 84  # the suites' effect units
SWEEPS: dict[str, tuple[str, list[float]]] = {
    "noise_sigma": ("noise_sigma", [0, 8, 16, 24, 32, 48, 64]),
    "motion_blur_px": ("motion_blur_px", [0, 1, 2, 3, 4, 6, 8]),
    "defocus_radius_px": ("defocus_radius_px", [0, 0.5, 1, 1.5, 2, 3, 4]),
    "dim": ("brightness_offset", [0, -40, -80, -120, -160, -200]),
    "low_contrast": ("contrast_gain", [1.0, 0.6, 0.4, 0.25, 0.15, 0.1, 0.05]),
}


def effect_config(kind: str, s: float) -> ImageEffectsConfig:
    if kind == "brightness_offset":
        return ImageEffectsConfig(brightness_offset_range=(s, s))
    if kind == "contrast_gain":
        return ImageEffectsConfig(contrast_gain_range=(s, s))
    return ImageEffectsConfig(**{kind: float(s)})


def poses(n: int, seed: int, hfov_deg: float, marker_half_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        h = rng.uniform(0.7, 2.8)
        r_max = max(0.0, h * math.tan(math.radians(hfov_deg / 2)) - marker_half_m * math.sqrt(2)) * 0.8
        r, th = r_max * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        out.append((np.array([r * math.cos(th), r * math.sin(th), -h]), yaw_quat(rng.uniform(-math.pi, math.pi))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=80)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="-")
    a = ap.parse_args(argv)
    if a.poses < 1:
        print("detector_limits: --poses must be >= 1", file=sys.stderr)
        return 2
    world = WorldConfig()
    marker: MarkerConfig = world.marker
    cam: CameraConfig = detector_camera(world.camera, PBVSConfig().resolution)
    scene = Scene.cached(marker, world.ground)
    renderer = CameraRenderer(cam, scene, channels=1)
    detector = MarkerDetector(marker, cam.K, cam.dist_coeffs)
    base = [(p + np.asarray(scene.marker_centre_ned) * np.array([1, 1, 0]), q)
            for p, q in poses(a.poses, a.seed, cam.hfov_deg, marker.size_m / 2)]
    frames = [renderer.render_gray(p, q) for p, q in base]
    k = cam.width_px / POLICY_PX
    result: dict[str, list[dict]] = {}
    for name, (kind, strengths) in SWEEPS.items():
        rows = []
        for s in strengths:
            cfg = effect_config(kind, s)
            fx = ImageEffects(scale_effects(cfg, k), np.random.default_rng([a.seed, 0xD7]))
            hits = sum(detector.detect(fx.apply(f)) is not None for f in frames)
            rows.append({"strength": s, "config": asdict(cfg), "detected": hits, "poses": len(frames),
                         "rate": hits / len(frames)})
            print(f"{name:18s} {s:7.2f}  {hits:3d}/{len(frames)}", file=sys.stderr)
        result[name] = rows
    doc = {"tool": "studies/detector_limits.py", "poses": a.poses, "seed": a.seed, "detector_px": cam.width_px,
           "units": f"strengths in {POLICY_PX} px units (suites/), blurs x{k:.2f} at the detector", "effects": result}
    text = json.dumps(doc, indent=1)
    if a.out == "-":
        print(text)
    else:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
