"""The one simulated world that training, the MAVLink SITL and the companion's sim camera share.

`WorldConfig` is the single description of the world (physics and control rates, vehicle
limits, wind, marker, ground, camera, home). Everything that must agree between training and
flying (the marker pose the SITL flies over and the pixels the sim camera renders) comes from
one `WorldConfig`, never from two sets of defaults.

Rates: the physics runs at `physics_rate_hz` (>= 200 Hz), the Python part of the cascade at
`controller.rate_hz` (50 Hz) and the policy decides at `control_rate_hz` (10 Hz). Each rate must
divide the one above it exactly; this is validated, as gym-pybullet-drones does.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sitl.camera import CameraConfig, GroundConfig, MarkerConfig
from sitl.controller import ControllerConfig
from sitl.errors import ConfigError
from sitl.flight_controller import FlightController, LandConfig, Primitive, VelocitySetpoint
from sitl.jsbsim_fdm import GeodeticOrigin, JSBSimQuad
from sitl.state import TouchdownEvent, VehicleState
from sitl.wind import WindConfig, WindModel

MIN_PHYSICS_RATE_HZ = 200


@dataclass(frozen=True)
class WorldConfig:
    physics_rate_hz: int = 200
    control_rate_hz: int = 10  # the policy's decision rate
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    land: LandConfig = field(default_factory=LandConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    marker: MarkerConfig = field(default_factory=MarkerConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    home: GeodeticOrigin = field(default_factory=GeodeticOrigin)
    # Linear rotor (induced) drag, N per m/s of body-horizontal airspeed. 0.3 gives a 1.4 kg quad
    # a drag time constant of ~5 s, within the range reported for small multicopters.
    rotor_drag_n_per_mps: float = 0.3

    def __post_init__(self) -> None:
        p, c, k = self.physics_rate_hz, self.control_rate_hz, self.controller.rate_hz
        for name, v in (("physics_rate_hz", p), ("control_rate_hz", c)):
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ConfigError(f"world.{name} = {v!r}: must be a positive integer (Hz)")
        if p < MIN_PHYSICS_RATE_HZ:
            raise ConfigError(f"world.physics_rate_hz = {p}: must be >= {MIN_PHYSICS_RATE_HZ} Hz for stable rate loops")
        if p % k:
            raise ConfigError(
                f"world.physics_rate_hz = {p} is not a whole multiple of controller.rate_hz = {k}; "
                f"choose e.g. {k * math.ceil(p / k)}"
            )
        if k % c:
            raise ConfigError(
                f"controller.rate_hz = {k} is not a whole multiple of world.control_rate_hz = {c}; "
                "the policy's decision period must be a whole number of controller periods"
            )
        if not math.isfinite(self.rotor_drag_n_per_mps) or self.rotor_drag_n_per_mps < 0:
            raise ConfigError(f"world.rotor_drag_n_per_mps = {self.rotor_drag_n_per_mps!r}: must be a finite number >= 0")
        for name in ("lat_deg", "lon_deg", "alt_m"):
            if not math.isfinite(getattr(self.home, name)):
                raise ConfigError(f"world.home.{name} must be finite")
        if not -90 <= self.home.lat_deg <= 90 or not -180 <= self.home.lon_deg <= 180:
            raise ConfigError(f"world.home = {self.home}: latitude must be in [-90, 90], longitude in [-180, 180]")

    @property
    def physics_steps_per_controller(self) -> int:
        return self.physics_rate_hz // self.controller.rate_hz

    @property
    def controller_steps_per_control(self) -> int:
        return self.controller.rate_hz // self.control_rate_hz

    def replace(self, **changes: Any) -> WorldConfig:
        return dataclasses.replace(self, **changes)


class World:
    """Physics + flight controller + wind, stepped deterministically; renders the true camera view."""

    def __init__(self, config: WorldConfig | None = None, seed: int = 0) -> None:
        self.config = config or WorldConfig()
        self.fdm = JSBSimQuad(self.config.physics_rate_hz, self.config.home, self.config.rotor_drag_n_per_mps)
        self.fc = FlightController(self.fdm, self.config.controller, self.config.land)
        self.rng = np.random.default_rng(seed)
        self.wind = WindModel(self.config.wind, self.rng)
        self._renderers: dict[CameraConfig, Any] = {}
        self._scene = None
        self.touchdown: TouchdownEvent | None = None
        self._last_vd = 0.0
        self._was_on_ground = True
        self.reset(seed)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        seed: int | None = None,
        pos_ned_m: np.ndarray | None = None,
        yaw_rad: float = 0.0,
        airborne: bool = False,
        settle_s: float = 0.0,
    ) -> VehicleState:
        """Place the vehicle. `airborne=True` spawns it armed in position hold at `pos_ned_m`,
        then flies `settle_s` seconds of hold so motors and attitude are in steady hover."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        pos = np.array([0.0, 0.0, -self.fdm.rest_height_m]) if pos_ned_m is None else np.asarray(pos_ned_m, float)
        if not np.all(np.isfinite(pos)):
            raise ValueError(f"start position must be finite, got {pos}")
        self.fdm.reset(pos, yaw_rad, spin_up_throttle=self.config.controller.hover_throttle if airborne else None)
        self.wind.reset(self.rng)
        self.fdm.set_wind_ned_mps(self.wind.step(0.0))
        self.fc.reset(armed=airborne, airborne=airborne)
        self.touchdown = None
        self._was_on_ground = self.fdm.on_ground()
        self._last_vd = 0.0
        if airborne and settle_s > 0:
            self.fc.hold_ned = (float(pos[0]), float(pos[1]), float(pos[2]))
            self.run_for(settle_s)
        return self.state()

    # ------------------------------------------------------------------- step
    def controller_step(self) -> None:
        """One controller period: wind, cascade, then the physics sub-steps."""
        fc, fdm = self.fc, self.fdm
        if self.wind.active:
            fdm.set_wind_ned_mps(self.wind.step(fc.dt_s))
        fc.update()
        fdm.update_rotor_drag()
        fdm.step(self.config.physics_steps_per_controller)
        k = fdm.kinematics()
        on_ground = fdm.on_ground()
        if on_ground and not self._was_on_ground:
            self.touchdown = TouchdownEvent(fdm.time_s, np.array(k[:3]), self._last_vd)
        self._was_on_ground = on_ground
        self._last_vd = k[5]

    def step_control(self, setpoint: VelocitySetpoint | None = None) -> VehicleState:
        """Advance one decision period (1 / control_rate_hz) with an optional velocity setpoint."""
        if setpoint is not None:
            self.fc.set_velocity(setpoint)
        for _ in range(self.config.controller_steps_per_control):
            self.controller_step()
        return self.state()

    def run_for(self, duration_s: float) -> VehicleState:
        n = int(round(duration_s * self.config.controller.rate_hz))
        for _ in range(n):
            self.controller_step()
        return self.state()

    # ------------------------------------------------------------------ state
    def state(self) -> VehicleState:
        return self.fdm.state()

    @property
    def time_s(self) -> float:
        return self.fdm.time_s

    @property
    def primitive(self) -> Primitive:
        return self.fc.primitive

    # ----------------------------------------------------------------- camera
    @property
    def scene(self):
        """Ground texture and marker, built once per world (the costly part of the camera)."""
        if self._scene is None:
            from sitl.render import Scene

            self._scene = Scene(self.config.marker, self.config.ground)
        return self._scene

    def renderer(self, camera: CameraConfig | None = None):
        """A renderer for this world's scene; `camera` defaults to the world's camera."""
        from sitl.render import CameraRenderer

        cam = camera or self.config.camera
        r = self._renderers.get(cam)
        if r is None:
            r = CameraRenderer(cam, self.scene)
            self._renderers[cam] = r
        return r

    def render(self, camera: CameraConfig | None = None, state: VehicleState | None = None) -> np.ndarray:
        s = state or self.state()
        return self.renderer(camera).render(s.pos_ned_m, s.quat_wxyz)
