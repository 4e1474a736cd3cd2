"""`LandingEnv`: the paper's landing task (section 4.1) as a gymnasium 1.x environment.

In-process on the shared `mavsim.world.World` (JSBSim F450 + PX4-like cascade), no MAVLink.

Observation  uint8 Box, channel-first frame stack (see `mavland.observation`):
             (frame_stack*C, H, W) = (12, 84, 84) by default (4 RGB frames, oldest first);
             `grayscale=True` -> C=1, `resolution_px=64` -> 64x64. One frame per decision,
             rendered from the true 6-DoF pose (tilt included) at the policy resolution and FOV,
             optional `mavsim.image_effects`, then `mavland.observation.preprocess`.
             With `telemetry` (names of mavland.observation.TELEMETRY_FIELDS) the observation is a
             Dict {"frames": that stack, "telemetry": (n,) float32} from the true state.
Action       Discrete(9), `mavland.actions`: (vx, vy) in {-0.15, 0, +0.15} m/s, body frame
             (vx forward, vy right), constant 0.1 m/s descent, held for one 10 Hz period.
Reward       eq. (8) each step, r = MAX_R * (z / init_z) * alpha - d * beta, with
             MAX_R = alpha = beta = 1 (the paper leaves them unstated; with these a clean landing
             from 2.8 m returns ~120-140, the paper's plateau is ~140), z = CG height above
             ground after the step, init_z = start_altitude_m, d = horizontal distance CG ->
             marker centre (m). Optional precision terms (off by default, the paper's reward):
             `landing_bonus` graded by touchdown error on landing, and potential-based shaping
             `shaping_gamma * Phi(s') - Phi(s)` with Phi = -shaping_weight * d (0 at a terminal), and
             a per-step `centring_reward * max(0, 1 - d / centring_radius_m)` while flying or landing.
Termination, checked in this order after each step:
  left_cube   z < low_altitude_m (0.53 m, the paper's threshold) and the CG is outside the cube
              |x|, |y| <= cube_half_width_m (0.15 m) around the marker centre, in the marker's
              axes: reward = -5 (replaces eq. 8), terminated.
  landed      z <= land_altitude_m (0.20 m CG height: gear ~5 cm above the ground) or ground
              contact: reward = eq. (8), terminated; info["touchdown_error_m"] = d at that step
              (None in every other info).
  marker_lost z >= low_altitude_m and the projected marker centre is outside the image
              (pixel area [-0.5, W-0.5] x [-0.5, H-0.5], true pose incl. tilt, or behind the
              camera): reward = -10 (replaces eq. 8), terminated.
  timeout     650 steps without any of the above: truncated (not terminated), reward eq. (8).
Presets      `paper`: start 2.8 m above ground, 0.5 m north and 0.3 m east of the marker centre,
             yaw 0 (the paper's start is fixed but unstated); the marker is fully in view there.
             `randomized`: 2.8 m, yaw uniform in [-pi, pi), x-y uniform over the set where all
             four marker corners are in the image at least `start_margin_px` (4 px of a 64 px image,
             START_MARGIN_REFERENCE_PX, whatever the env renders; ~0.1 m) from
             its border, at level attitude; optional wind and image effects.
Seeding      `reset(seed=...)` seeds `self.np_random` (gymnasium); every random draw of an
             episode (start, yaw, wind, image noise, the world's gust RNG) comes from it, and each
             episode runs on a freshly built `World` (3 ms), so an episode depends only on its
             reset seed, never on what the env ran before (JSBSim keeps engine state across its
             own resets; a reused World differs at the 1e-9 m level).
Vector envs  `make_vector_env` uses `AutoresetMode.SAME_STEP`: the step that ends an episode
             returns the first observation of the next one, with the last observation of the
             ended one in `info["final_obs"]` (and its info in `info["final_info"]`), so a
             replay buffer never sees a fake transition across the boundary (NEXT_STEP would
             need the trainer to drop one step per episode).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, choice, integer, number, span
from mavland import actions as A
from mavland import task as T
from mavland.observation import (
    FRAMES_KEY,
    PAD_FIELDS,
    TELEMETRY_KEY,
    FrameStacker,
    ObservationSpec,
    hold_below,
    telemetry_fields,
)
from mavland.task import OUTCOMES, Outcome, in_cube, landing_bonus, landing_reward  # re-exported: the env's outcomes and reward
from mavsim.camera import MAX_IMAGE_PX, CameraConfig
from mavsim.flight_controller import Frame, VelocitySetpoint
from mavsim.geometry import pinhole_half_fov_rad, quat_yaw, yaw_quat
from mavsim.image_effects import ImageEffects, ImageEffectsConfig
from mavsim.pad_motion import to_pad_frame
from mavsim.render import CameraRenderer, Scene
from mavsim.state import VehicleState
from mavsim.wind import MAX_GUST_STD_MPS, MAX_WIND_SPEED_MPS, WindConfig
from mavsim.world import World, WorldConfig

__all__ = [
    "ENV_ID",
    "OUTCOMES",
    "LandingEnvConfig",
    "LandingEnv",
    "landing_reward",
    "observation_spec",
    "make_vector_env",
    "register_env",
]

ENV_ID = "mavland/Landing-v0"
# `start_margin_px` is in pixels of an image this wide (the shipped policy's 64 px), whatever the
# env renders: a policy at 48 px or a controller at 84 px get the same random starts for a seed.
START_MARGIN_REFERENCE_PX = 64
PRESETS = ("paper", "randomized", "custom")
_MAX_SPAWN_TRIES = 10_000


@dataclass(frozen=True)
class LandingEnvConfig:
    """Everything that defines the task; frozen, hashable, picklable (for worker processes)."""

    preset: str = choice("paper", PRESETS)
    world: WorldConfig = field(default_factory=WorldConfig)
    # observation
    resolution_px: int = integer(84, 8, MAX_IMAGE_PX)  # the camera's own limit
    grayscale: bool = False
    frame_stack: int = integer(4, 1)
    # decisions between stacked frames (1: consecutive, the paper's): a stack of K spans (K - 1) x this many
    frame_interval: int = integer(1, 1, 16)
    # autopilot telemetry fed beside the frames (mavland.observation.TELEMETRY_FIELDS); () = camera only
    telemetry: tuple[str, ...] = ()
    # > 0: the oldest stacked frame holds the newest taken at or above this height (ObservationSpec.hold_below_m)
    hold_below_m: float = 0.0
    # the pad estimate (pad_vel_* inputs) carries on from the pad's image motion below the marker's last detection
    pad_flow: bool = False
    # start
    start_altitude_m: float = number(T.START_ALTITUDE_M, 0.0, 50.0, lo_open=True)
    start_offset_ne_m: tuple[float, float] | None = span((0.5, 0.3), ordered=False, optional=True,
                                                         shape="[north, east] in m")  # from the marker centre; None = random
    start_yaw_deg: float | None = number(0.0, optional=True)  # None = uniform in [-180, 180)
    # random starts: marker corners at least this far inside the image, in pixels of a
    # START_MARGIN_REFERENCE_PX-wide image (scaled with the resolution: the same starts at every resolution)
    start_margin_px: float = number(4.0, 0.0)
    # random starts only: at least this far (horizontally, m) from the marker centre; 0 = the whole view cone.
    # Rejection inside the view cone, so the far starts keep the cone's shape (issue 20: the far starts a
    # uniform cone draws rarely are where the checker ground's failures are)
    start_offset_min_m: float = number(0.0, 0.0, 50.0)
    settle_s: float = number(0.5, 0.0)  # hover this long at the start before the first observation
    # actions
    speed_mps: float = number(A.SPEED_MPS, 0.0, 3.0, lo_open=True)  # the paper table's one level (its only scale)
    descent_mps: float = number(A.DESCENT_MPS, 0.0, 1.0)
    action_table: str = choice("paper", tuple(A.ACTION_TABLES))  # mavland.actions.ACTION_TABLES: "paper" (9 actions) or "moving" (75, with yaw rates)
    # reward and episode ends
    max_r: float = 1.0
    alpha: float = 1.0
    beta: float = 1.0
    marker_lost_penalty: float = T.MARKER_LOST_PENALTY
    left_cube_penalty: float = T.LEFT_CUBE_PENALTY
    low_altitude_m: float = number(T.LOW_ALTITUDE_M, 0.0)
    cube_half_width_m: float = number(T.CUBE_HALF_WIDTH_M, 0.0, lo_open=True)
    land_altitude_m: float = number(T.LAND_ALTITUDE_M, 0.0)
    # precision incentives on top of eq. (8) (0 = off, the paper's reward; docs/TRAINING.md):
    # landed: + landing_bonus * max(0, 1 - d / landing_bonus_radius_m)
    landing_bonus: float = number(0.0, 0.0, 1000.0)
    landing_bonus_radius_m: float = number(T.CUBE_HALF_WIDTH_M, 0.0, 10.0, lo_open=True)
    # each step: + shaping_gamma * Phi(s') - Phi(s), Phi = -shaping_weight * d (Ng et al. 1999; Phi = 0 at
    # the terminal state, so it changes no optimal policy when shaping_gamma is the learner's gamma)
    shaping_weight: float = number(0.0, 0.0, 1000.0)
    shaping_gamma: float = number(1.0, 0.0, 1.0)
    # each step that does not end the episode badly (flying or landed): + centring_reward *
    # max(0, 1 - d / centring_radius_m): pays for being over the marker all the way down. Positive, so
    # unlike a larger beta it never makes ending the episode early (-10 / -5) worth more than flying on.
    centring_reward: float = number(0.0, 0.0, 100.0)
    centring_radius_m: float = number(0.05, 0.0, 10.0, lo_open=True)
    marker_lost_rule: str = choice("center", ("center", "all_corners"))  # "center" or "all_corners" (mavsim.render.CameraRenderer)
    max_steps: int = integer(T.MAX_STEPS, 1)
    # disturbances (per episode, drawn from the env's np_random)
    # steady wind, uniform; direction uniform (mavsim.wind.WindConfig's limits, checked here: a bad range fails now)
    wind_speed_range_mps: tuple[float, float] = span((0.0, 0.0), 0.0, MAX_WIND_SPEED_MPS)
    wind_gust_std_mps: float = number(0.0, 0.0, MAX_GUST_STD_MPS)
    image_effects: ImageEffectsConfig | None = None
    # the camera the frames come from when it is not the policy's own (None): any size, FOV and OpenCV distortion
    # (mavsim.lens); each frame is undistorted, cropped to the policy's FOV and resized, as the companion does
    # with a calibrated camera. The episode's rules (marker in view) stay the policy camera's.
    sensor_camera: CameraConfig | None = None

    # the rules between keys (mavkit.schema): (key, other, why)
    CONFLICTS: ClassVar = (("frame_interval", "hold_below_m", "choose one: a held frame stands in the plain stack's oldest"),
                           ("speed_mps", "action_table", "it scales the paper table only; another table's levels are its own"))
    BELOW: ClassVar = (("land_altitude_m", "start_altitude_m"),)

    def __post_init__(self) -> None:
        check_fields(self, lambda key, value, why: ConfigError(f"landing_env.{key}: got {value!r}; {why}"))  # types, ranges
        if not isinstance(self.world, WorldConfig):
            raise ConfigError(f"landing_env.world: got {type(self.world).__name__}; must be a mavsim.world.WorldConfig")
        try:
            object.__setattr__(self, "telemetry", telemetry_fields(self.telemetry, "landing_env.telemetry"))
            object.__setattr__(self, "hold_below_m", hold_below(self.hold_below_m, self.telemetry, "landing_env.hold_below_m"))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if self.start_offset_min_m > 0 and self.start_offset_ne_m is not None:
            raise ConfigError(
                f"landing_env.start_offset_min_m = {self.start_offset_min_m}: applies to random starts only, "
                f"but start_offset_ne_m is fixed at {self.start_offset_ne_m}; set one of the two")
        self._check_cameras()

    def _check_cameras(self) -> None:
        if self.image_effects is not None and not isinstance(self.image_effects, ImageEffectsConfig):
            raise ConfigError("landing_env.image_effects: must be a mavsim.image_effects.ImageEffectsConfig or None")
        if self.world.camera.has_distortion:
            raise ConfigError("landing_env.world.camera: has distortion, but the world camera is the policy's ideal "
                              "pinhole camera; give the distorted camera as sensor_camera (mavland eval --calibration)")
        if self.sensor_camera is not None:
            if not isinstance(self.sensor_camera, CameraConfig):
                raise ConfigError("landing_env.sensor_camera: must be a mavsim.camera.CameraConfig or None")
            from mavsim.lens import Undistorter

            fov = Undistorter.for_camera(self.sensor_camera).hfov_deg
            if fov + 1e-6 < self.camera.effective_hfov_deg:
                raise ConfigError(f"landing_env.sensor_camera: undistorted it spans {fov:.1f} deg, narrower than the "
                                  f"policy camera's {self.camera.effective_hfov_deg:.1f} deg")
        pad = sorted(PAD_FIELDS.intersection(self.telemetry))
        if pad and (self.image_effects is not None or self.sensor_camera is not None):
            raise ConfigError(f"landing_env.telemetry: {pad} (the camera's pad estimate) fly on the pinhole world camera "
                              "without image effects; leave image_effects and sensor_camera unset")
        if self.pad_flow and not pad:
            raise ConfigError(f"landing_env.pad_flow = true: the pad estimate's image motion needs its inputs in "
                              f"telemetry ({', '.join(sorted(PAD_FIELDS))})")

    # ---------------------------------------------------------------- presets
    @classmethod
    def paper(cls, **overrides: Any) -> LandingEnvConfig:
        """Fixed start: 2.8 m, 0.5 m N / 0.3 m E of the marker, yaw 0, no wind, clean images."""
        return cls(**{"preset": "paper", **overrides})

    @classmethod
    def randomized(
        cls, wind: bool = False, image_effects: bool | ImageEffectsConfig | None = False, **overrides: Any
    ) -> LandingEnvConfig:
        """Random start over the marker-fully-in-view cone, random yaw.

        `wind=True`: steady wind 0..1 m/s from a random direction plus 0.2 m/s gusts.
        `image_effects=True`: sensor noise (sigma 3), brightness +-20, contrast 0.8..1.2, defocus 0.5 px;
        an `ImageEffectsConfig` is used as given.
        """
        kw: dict[str, Any] = {"preset": "randomized", "start_offset_ne_m": None, "start_yaw_deg": None}
        if wind:
            kw.update(wind_speed_range_mps=(0.0, 1.0), wind_gust_std_mps=0.2)
        if isinstance(image_effects, ImageEffectsConfig):
            kw["image_effects"] = image_effects
        elif image_effects not in (None, False, True):
            raise ConfigError(
                f"landing_env.image_effects: got {image_effects!r}; pass True/False or an ImageEffectsConfig"
            )
        elif image_effects:
            kw["image_effects"] = ImageEffectsConfig(
                noise_sigma=3.0, brightness_offset_range=(-20.0, 20.0), contrast_gain_range=(0.8, 1.2),
                defocus_radius_px=0.5,
            )
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> LandingEnvConfig:
        if name == "paper":
            return cls.paper(**overrides)
        if name == "randomized":
            return cls.randomized(**overrides)
        if name == "custom":
            return cls(**{"preset": "custom", **overrides})
        raise ConfigError(f"landing_env.preset: got {name!r}; use one of {', '.join(PRESETS)}")

    def replace(self, **changes: Any) -> LandingEnvConfig:
        return dataclasses.replace(self, **changes)

    # ---------------------------------------------------------------- derived
    @property
    def camera(self) -> CameraConfig:
        """The world's camera at the policy resolution (same FOV and mount)."""
        cam = self.world.camera
        if (cam.width_px, cam.height_px) == (self.resolution_px, self.resolution_px):
            return cam
        if cam.width_px != cam.height_px:
            raise ConfigError(
                f"landing_env.world.camera: {cam.width_px}x{cam.height_px} is not square; the policy image is "
                f"{self.resolution_px}x{self.resolution_px}"
            )
        return cam.with_resolution(self.resolution_px, self.resolution_px)

    @property
    def actions(self) -> A.ActionTable:
        """The action table (mavland.actions): index -> body velocity and yaw rate."""
        return A.table_named(self.action_table, self.speed_mps, self.descent_mps)

    @property
    def observation(self) -> ObservationSpec:
        cam = self.camera
        return ObservationSpec(
            width_px=self.resolution_px, height_px=self.resolution_px, grayscale=bool(self.grayscale),
            frame_stack=self.frame_stack, hfov_deg=cam.effective_hfov_deg, decision_rate_hz=float(self.world.control_rate_hz),
            telemetry=self.telemetry, hold_below_m=float(self.hold_below_m), frame_interval=self.frame_interval,
            pad_flow=bool(self.pad_flow),
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def observation_spec(config: LandingEnvConfig | None = None) -> dict[str, Any]:
    """The observation (and action/camera) description a policy card records."""
    cfg = config or LandingEnvConfig()
    cam = cfg.camera
    fx, fy, cx, cy = cam.intrinsics
    d = cfg.observation.to_dict()
    d["camera"] = {
        "width_px": cam.width_px,
        "height_px": cam.height_px,
        "hfov_deg": d["hfov_deg"],
        "intrinsics_fx_fy_cx_cy": [fx, fy, cx, cy],
        "distortion": "none",
        "mount_offset_body_m": list(cam.mount_offset_body_m),
        "mount_rpy_deg": list(cam.mount_rpy_deg),
        "orientation": "down-looking; image x = body right, image y = body backward (image up = nose)",
    }
    d["actions"] = cfg.actions.spec(cfg.world.control_rate_hz)
    d["task"] = {
        "preset": cfg.preset,
        "start_altitude_m": cfg.start_altitude_m,
        "low_altitude_m": cfg.low_altitude_m,
        "cube_half_width_m": cfg.cube_half_width_m,
        "land_altitude_m": cfg.land_altitude_m,
        "max_steps": cfg.max_steps,
        "reward": {"max_r": cfg.max_r, "alpha": cfg.alpha, "beta": cfg.beta,
                   "marker_lost": cfg.marker_lost_penalty, "left_cube": cfg.left_cube_penalty},
        "marker": {"dictionary": cfg.world.marker.dictionary, "id": cfg.world.marker.marker_id,
                   "size_m": cfg.world.marker.size_m, "pad_size_m": cfg.world.marker.pad_size_m},
    }
    return d


class LandingEnv(gym.Env):
    """Land on the ArUco marker from the down-looking camera. See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: LandingEnvConfig | None = None, render_mode: str | None = None,
                 preset: str | None = None, **overrides: Any) -> None:
        if config is None:
            config = LandingEnvConfig.from_preset(preset or "paper", **overrides)
        else:
            if preset is not None and preset != config.preset:
                raise ValueError(f"give either a config (preset {config.preset!r}) or preset={preset!r}, not both")
            if overrides:
                config = config.replace(**overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.config = cfg = config
        self.render_mode = render_mode
        self.metadata = {**LandingEnv.metadata, "render_fps": cfg.world.control_rate_hz}
        self.spec_obs = cfg.observation
        frames_space = spaces.Box(0, 255, self.spec_obs.shape, np.uint8)
        if cfg.telemetry:
            n = len(cfg.telemetry)
            self.observation_space = spaces.Dict({
                FRAMES_KEY: frames_space,
                TELEMETRY_KEY: spaces.Box(-np.inf, np.inf, (n,), np.float32),
            })
        else:
            self.observation_space = frames_space
        self.actions = table = cfg.actions
        self.action_space = spaces.Discrete(table.n)
        self._setpoints = tuple(
            VelocitySetpoint(vx, vy, vz, Frame.BODY, yaw_rate_radps=math.radians(w))
            for vx, vy, vz, w in (table.command(a) for a in range(table.n)))
        self._camera = cfg.camera
        self._renderer = CameraRenderer(self._camera, Scene.cached(cfg.world.marker, cfg.world.ground), channels=3)
        self._sensor = self._undistort = None
        if cfg.sensor_camera is not None:  # another camera than the policy's: rendered, then the companion's frame path
            from mavsim.lens import Undistorter, make_renderer

            sensor = dataclasses.replace(cfg.sensor_camera, mount_offset_body_m=self._camera.mount_offset_body_m,
                                         mount_rpy_deg=self._camera.mount_rpy_deg)
            self._sensor = make_renderer(sensor, self._renderer.scene, channels=3)
            self._undistort = Undistorter.for_camera(sensor)
        self._stacker = FrameStacker(self.spec_obs, src_hfov_deg=None if self._undistort is None else self._undistort.hfov_deg)
        self._pad_estimator = None
        if self.spec_obs.needs_pad_estimate:  # the pad_vel_* inputs: the camera's estimate, made as the companion makes
            from mavland.pad_estimate import PadEstimator  # it: on one frame at the estimator's resolution, from which

            self._pad_estimator = PadEstimator(cfg.world.marker, cfg.world.camera, flow=cfg.pad_flow)  # the policy image is cut too
            self._sensor = CameraRenderer(self._pad_estimator.camera, self._renderer.scene, channels=3)
        m = cfg.world.marker
        self._marker_ne = (float(m.centre_ne_m[0]), float(m.centre_ne_m[1]))
        psi = math.radians(m.yaw_deg)
        self._marker_yaw_rad = psi  # the cube zone is in the marker's axes (mavland.task.in_cube)
        self._motion = cfg.world.pad_motion  # a moving pad (mavsim.pad_motion): cameras and rules see it from its frame
        self._t0 = 0.0  # sim time of the episode's start (the pad's motion counts from it)
        self.world: World | None = None
        self._effects: ImageEffects | None = None
        self._state: VehicleState | None = None
        self._frame: np.ndarray | None = None
        self._steps = 0
        self._d = 0.0  # horizontal distance to the marker at the last observation (for shaping)
        self._done = True
        self.episode_return = 0.0

    # ------------------------------------------------------------------ API
    @property
    def state(self) -> VehicleState:
        """True vehicle state after the last reset/step (privileged; for oracles and logging)."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    @property
    def episode_start(self) -> dict[str, Any]:
        """The current episode's start: offset_ne_m (from the marker), yaw_rad, altitude_m."""
        return dict(self._start)

    @property
    def marker_centre_ne_m(self) -> tuple[float, float]:
        """The marker's centre now (north, east, m): where it is configured, moved by the pad's motion."""
        if not self._motion.moves or self._state is None:
            return self._marker_ne
        dn, de, _ = self._motion.displacement(float(self._state.time_s) - self._t0)
        return (self._marker_ne[0] + dn, self._marker_ne[1] + de)

    @property
    def renderer(self) -> CameraRenderer:
        return self._renderer

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Options: `start_offset_ne_m` (n, e) and/or `start_yaw_deg` and/or `start_altitude_m`
        override the preset's start for this episode (used by the trajectory figures)."""
        super().reset(seed=seed)
        cfg, rng = self.config, self.np_random
        options = options or {}
        alt = float(options.get("start_altitude_m", cfg.start_altitude_m))
        self._init_z = alt
        yaw_deg = options.get("start_yaw_deg", cfg.start_yaw_deg)
        yaw = float(rng.uniform(-math.pi, math.pi)) if yaw_deg is None else math.radians(float(yaw_deg))
        off = options.get("start_offset_ne_m", cfg.start_offset_ne_m)
        offset = self._sample_offset(alt, yaw) if off is None else (float(off[0]), float(off[1]))
        wcfg = cfg.world
        lo, hi = cfg.wind_speed_range_mps
        if hi > 0 or cfg.wind_gust_std_mps > 0:
            wcfg = wcfg.replace(wind=WindConfig(
                speed_mps=float(rng.uniform(lo, hi)), from_deg=float(rng.uniform(0.0, 360.0)),
                gust_std_mps=cfg.wind_gust_std_mps, gust_vertical_std_mps=0.0,
                gust_tau_s=wcfg.wind.gust_tau_s,
            ))
        world_seed = int(rng.integers(0, 2**31 - 1))
        fx_seed = int(rng.integers(0, 2**31 - 1))
        # a pad with drawn heading / yaw: drawn after the seeds, and only then (a still pad's episodes stay as they were)
        self._motion = wcfg.pad_motion.drawn_for_episode(rng)
        # what rebuilds this episode elsewhere (`mavland benchmark --via sitl`: the SITL's world seed,
        # the companion camera's image-effects seed)
        self.world_seed, self.image_effects_seed = world_seed, fx_seed
        # A fresh World per episode: the episode then depends on its seed only (see module doc).
        self.world = World(wcfg, seed=world_seed)
        pos = np.array([self._marker_ne[0] + offset[0], self._marker_ne[1] + offset[1], -alt])
        self._state = self.world.reset(seed=world_seed, pos_ned_m=pos, yaw_rad=yaw, airborne=True, settle_s=cfg.settle_s)
        self._t0 = float(self._state.time_s)
        self._effects = ImageEffects(cfg.image_effects, np.random.default_rng(fx_seed)) if cfg.image_effects else None
        self._steps = 0
        self._done = False
        self.episode_return = 0.0
        self._start = {"offset_ne_m": offset, "yaw_rad": yaw, "altitude_m": alt}
        p0 = self._state.pos_ned_m
        self._d = math.hypot(float(p0[0]) - self._marker_ne[0], float(p0[1]) - self._marker_ne[1])  # shaping's Phi(s_0)
        self._stacker.reset()
        if self._pad_estimator is not None:
            self._pad_estimator.reset()
        obs = self._observe()
        info = self._info(self._state, None, None)
        info["start_offset_ne_m"] = np.array(offset)
        info["start_yaw_rad"] = yaw
        return obs, info

    def step(self, action):
        a = int(action)
        if not 0 <= a < len(self._setpoints) or a != action:
            raise ValueError(f"action must be an integer in 0..{len(self._setpoints) - 1}, got {action!r}")
        return self._advance(self._setpoints[a])

    def setpoint(self, action: int) -> VelocitySetpoint:
        """The velocity setpoint an action index flies (body frame, the table's yaw rate)."""
        return self._setpoints[action]

    def step_setpoint(self, setpoint: VelocitySetpoint):
        """Step with a continuous velocity setpoint instead of an action index (for classical
        controllers such as aruco-pbvs); reward and termination are exactly those of `step`."""
        if not isinstance(setpoint, VelocitySetpoint) or not setpoint.is_finite():
            raise ValueError(f"step_setpoint needs a finite VelocitySetpoint, got {setpoint!r}")
        return self._advance(setpoint)

    def _advance(self, setpoint: VelocitySetpoint):
        if self._done:
            raise RuntimeError("episode is over; call reset()")
        cfg = self.config
        s = self.world.step_control(setpoint)  # type: ignore[union-attr]
        self._state = s
        self._steps += 1
        obs = self._observe()
        p, q = self.view_pose()  # the pad's frame: the still scene's marker is where the pad is now
        z = -float(p[2])
        dn, de = float(p[0]) - self._marker_ne[0], float(p[1]) - self._marker_ne[1]
        d = math.hypot(dn, de)
        terminated = False
        outcome = None
        touchdown: float | None = None
        if z < cfg.low_altitude_m and not self._in_cube(dn, de):
            reward, terminated, outcome = cfg.left_cube_penalty, True, Outcome.LEFT_CUBE
        elif z <= cfg.land_altitude_m or s.on_ground:
            reward, terminated, outcome = self._eq8(z, d), True, Outcome.LANDED
            reward += landing_bonus(d, cfg.landing_bonus, cfg.landing_bonus_radius_m)
            touchdown = d
        elif z >= cfg.low_altitude_m and not self._renderer.marker_in_view(p, q, cfg.marker_lost_rule):
            reward, terminated, outcome = cfg.marker_lost_penalty, True, Outcome.MARKER_LOST
        else:
            reward = self._eq8(z, d)
        if outcome in (None, Outcome.LANDED):
            reward += landing_bonus(d, cfg.centring_reward, cfg.centring_radius_m)  # the same graded form
        if cfg.shaping_weight > 0.0:  # Phi(s) = -w d; Phi(terminal) = 0
            reward += (0.0 if terminated else -cfg.shaping_gamma * cfg.shaping_weight * d) + cfg.shaping_weight * self._d
        self._d = d
        truncated = not terminated and self._steps >= cfg.max_steps
        if truncated:
            outcome = Outcome.TIMEOUT
        self._done = terminated or truncated
        self.episode_return += reward
        info = self._info(s, outcome, touchdown, z=z, d=d)
        return obs, float(reward), terminated, truncated, info

    def render(self):
        """The latest camera frame, (H, W, 3) RGB uint8 at the policy resolution (after image effects)."""
        if self._frame is None:
            return None
        return self._frame.copy()

    def render_camera(self, camera: CameraConfig | None = None) -> np.ndarray:
        """The true view from the current pose with another camera (e.g. a 640x480 detector camera)."""
        cam = camera or self._camera
        r = self._renderer if cam == self._camera else CameraRenderer(cam, self._renderer.scene)
        return r.render_rgb(*self.view_pose())

    def view_pose(self) -> tuple[Any, Any]:
        """(position NED, quaternion) the cameras render from: the vehicle's pose, in the frame of the pad's
        configured pose when the pad moves (`mavsim.pad_motion.to_pad_frame`; the vehicle's own pose when still)."""
        s = self._state
        return to_pad_frame(s.pos_ned_m, s.quat_wxyz, float(s.time_s) - self._t0, self._marker_ne, self._motion)

    @property
    def pad_motion(self):
        """This episode's pad motion (`mavsim.pad_motion.PadMotion`), its per-episode draws made."""
        return self._motion

    @property
    def pad_yaw_rad(self) -> float:
        """The pad's heading now (rad, NED): the marker's configured yaw, turned by the pad's motion."""
        if not self._motion.moves or self._state is None:
            return self._marker_yaw_rad
        return self._marker_yaw_rad + self._motion.displacement(float(self._state.time_s) - self._t0)[2]

    @property
    def pad_velocity_ne_mps(self) -> tuple[float, float]:
        """The pad's north / east velocity now ((0, 0) for a still pad)."""
        if not self._motion.moves or self._state is None:
            return (0.0, 0.0)
        return self._motion.velocity(float(self._state.time_s) - self._t0)

    def close(self) -> None:
        self.world = None

    # ------------------------------------------------------------ internals
    def _eq8(self, z: float, d: float) -> float:
        c = self.config
        return landing_reward(z, d, self._init_z, c.max_r, c.alpha, c.beta)

    def _in_cube(self, dn: float, de: float) -> bool:
        return in_cube(dn, de, self._marker_yaw_rad, self.config.cube_half_width_m)  # mavland.task: one rule

    def _observe(self) -> Any:
        s = self._state
        frame = (self._sensor or self._renderer).render_rgb(*self.view_pose())  # type: ignore[union-attr]
        if self._effects is not None:
            frame = self._effects.apply(frame)
        if self._undistort is not None:
            frame = self._undistort(frame)
        self._frame = frame
        if self.config.telemetry:  # what the autopilot reports, here from the true state (a perfect EKF)
            pad = None
            if self._pad_estimator is not None:  # the pad's velocity from the camera (mavland.pad_estimate), never the truth
                pad = self._pad_estimator.update(frame, s.time_s, s.pos_ned_m, s.quat_wxyz)
            return self._stacker.push_state(frame, s.vel_ned_mps, quat_yaw(s.quat_wxyz), s.pos_ned_m,  # type: ignore[union-attr]
                                            pad)
        return self._stacker.push(frame)

    def _info(self, s: VehicleState, outcome: str | None, touchdown: float | None,
              z: float | None = None, d: float | None = None) -> dict[str, Any]:
        p = s.pos_ned_m
        if z is None:
            z = -float(p[2])
        pv, qv = to_pad_frame(p, s.quat_wxyz, float(s.time_s) - self._t0, self._marker_ne, self._motion)
        dn, de = float(pv[0]) - self._marker_ne[0], float(pv[1]) - self._marker_ne[1]  # in the pad's configured axes
        if d is None:
            d = math.hypot(dn, de)
        # the vehicle's heading against the pad's, wrapped to [-180, 180): what an aligned landing makes 0
        heading_err = T.heading_error_deg(quat_yaw(qv), self._marker_yaw_rad)
        return {
            "heading_error_deg": heading_err,
            "pos_ned_m": p.copy(),
            "vel_ned_mps": s.vel_ned_mps.copy(),
            "euler_rpy_rad": s.euler_rpy_rad.copy(),
            "altitude_m": z,
            "time_s": s.time_s,
            "step": self._steps,
            "offset_ne_m": np.array((dn, de)),
            "distance_m": d,
            "outcome": outcome,
            "touchdown_error_m": touchdown,
            "episode_return": self.episode_return,
        }

    def _sample_offset(self, alt: float, yaw: float) -> tuple[float, float]:
        """Uniform over the offsets where all marker corners are in view (with margin), level attitude."""
        r = self._renderer
        cam = self._camera
        half_fov = pinhole_half_fov_rad(cam.width_px, cam.intrinsics[0])
        reach = (alt + 1.0) * math.tan(half_fov) * math.sqrt(2.0)
        q = yaw_quat(yaw)
        w, h = cam.width_px, cam.height_px
        # the margin is an angle, not a pixel count: the same starts at every policy resolution
        mg = self.config.start_margin_px * w / START_MARGIN_REFERENCE_PX
        d_min = self.config.start_offset_min_m
        for _ in range(_MAX_SPAWN_TRIES):
            n, e = (float(v) for v in self.np_random.uniform(-reach, reach, 2))
            if math.hypot(n, e) < d_min:
                continue
            pos = (self._marker_ne[0] + n, self._marker_ne[1] + e, -alt)
            uv = r.marker_corners_px(pos, q)
            if (uv[:, 0].min() >= -0.5 + mg and uv[:, 0].max() <= w - 0.5 - mg
                    and uv[:, 1].min() >= -0.5 + mg and uv[:, 1].max() <= h - 0.5 - mg):
                return (n, e)
        raise ConfigError(
            f"landing_env.start_altitude_m = {alt}: the marker never fits in view with margin "
            f"{self.config.start_margin_px} px (of {START_MARGIN_REFERENCE_PX}) at least {d_min} m off "
            "(start_offset_min_m); start higher, or lower start_margin_px or start_offset_min_m"
        )


def make_vector_env(num_envs: int, config: LandingEnvConfig | None = None, asynchronous: bool = False,
                    **overrides: Any) -> gym.vector.VectorEnv:
    """`num_envs` LandingEnvs with AutoresetMode.SAME_STEP (final_obs / final_info in info)."""
    from functools import partial

    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    cfg = config or LandingEnvConfig.from_preset(overrides.pop("preset", "paper"), **overrides)
    fns = [partial(LandingEnv, cfg) for _ in range(int(num_envs))]
    cls = AsyncVectorEnv if asynchronous else SyncVectorEnv
    return cls(fns, autoreset_mode=AutoresetMode.SAME_STEP)


def register_env() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="mavland.landing_env:LandingEnv")


register_env()
