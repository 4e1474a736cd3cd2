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

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, dotted_error, integer, number
from mavsim.camera import CameraConfig, GroundConfig, MarkerConfig
from mavsim.controller import ControllerConfig
from mavsim.errors import WorldDivergedError
from mavsim.flight_controller import FlightController, LandConfig, Primitive, VelocitySetpoint
from mavsim.geodesy import GeodeticOrigin
from mavsim.jsbsim_fdm import JSBSimQuad
from mavsim.pad_motion import PadMotion
from mavsim.state import TouchdownEvent, VehicleState
from mavsim.wind import WindConfig, WindModel

MIN_PHYSICS_RATE_HZ = 200
# 2 kHz: ten times the default. JSBSim's motor and rate-loop dynamics (time constants of tens of
# ms) are resolved long before that; more only multiplies the cost of every sim second.
MAX_PHYSICS_RATE_HZ = 2000
# Linear rotor drag: 0.3 N/(m/s) gives the F450 a drag time constant of ~5 s; 3 N/(m/s) (0.5 s,
# ten times the values reported for small multicopters) is the most the linear model is meant for.
MAX_ROTOR_DRAG_N_PER_MPS = 3.0
# Home. Latitude: the flat-earth east scale 1/cos(lat) is singular at the poles; 85 deg keeps the
# NED <-> geodetic mapping well conditioned. Altitude (AMSL): from the Dead Sea shore (-430 m) to
# 5000 m, where the F450 still hovers at 3 m (throttle 0.51, measured); at 7000 m it sags to
# 2.2 m and at 9000 m it cannot hold altitude (thin air).
MAX_HOME_ABS_LAT_DEG = 85.0
HOME_ALT_RANGE_M = (-500.0, 5000.0)

# Divergence guard (`check_kinematics`): beyond these the state is a numerical blow-up, not a
# flight. 10 km is far outside any ground patch (<= 1 km) and the flat-earth mapping; 100 m/s is
# ~3x the most the accepted limits allow (20 m/s commanded + 15 m/s wind); 1 m below ground is deeper than any gear
# compression (the ground plane is down = 0, the CG rests 0.15 m above it).
DIVERGED_MAX_DISTANCE_M = 10_000.0
DIVERGED_MAX_SPEED_MPS = 100.0
DIVERGED_MAX_DEPTH_M = 1.0


def check_kinematics(k: tuple[float, ...], time_s: float) -> None:
    """Raise `WorldDivergedError` if `k` = (n, e, d, vn, ve, vd, roll, pitch, yaw) is non-finite or absurd.

    Cheap on purpose (one sum, three comparisons): it runs after every controller period. The
    attitude quaternion is built from these Euler angles, so it is a unit quaternion whenever they
    are finite.
    """
    n, e, d, vn, ve, vd = k[0], k[1], k[2], k[3], k[4], k[5]
    why = None
    if not math.isfinite(n + e + d + vn + ve + vd + k[6] + k[7] + k[8]):
        why = "non-finite state"
    elif n * n + e * e + d * d > DIVERGED_MAX_DISTANCE_M**2:
        why = f"more than {DIVERGED_MAX_DISTANCE_M:g} m from home"
    elif vn * vn + ve * ve + vd * vd > DIVERGED_MAX_SPEED_MPS**2:
        why = f"faster than {DIVERGED_MAX_SPEED_MPS:g} m/s"
    elif d > DIVERGED_MAX_DEPTH_M:
        why = f"more than {DIVERGED_MAX_DEPTH_M:g} m below the ground"
    if why is not None:
        raise WorldDivergedError(
            f"world diverged at sim time {time_s:.2f} s ({why}): position NED [{n:.6g}, {e:.6g}, {d:.6g}] m, "
            f"velocity NED [{vn:.6g}, {ve:.6g}, {vd:.6g}] m/s, roll/pitch/yaw [{k[6]:.4g}, {k[7]:.4g}, {k[8]:.4g}] rad"
        )


@dataclass(frozen=True)
class WorldConfig:
    physics_rate_hz: int = integer(200, MIN_PHYSICS_RATE_HZ, MAX_PHYSICS_RATE_HZ, note="Hz (>= 200 for stable rate loops)")
    control_rate_hz: int = integer(10, 1, note="Hz")  # the policy's decision rate
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    land: LandConfig = field(default_factory=LandConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    marker: MarkerConfig = field(default_factory=MarkerConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    home: GeodeticOrigin = field(default_factory=GeodeticOrigin)
    pad_motion: PadMotion = field(default_factory=PadMotion)  # the marker pad's motion (mavsim.pad_motion)
    # Linear rotor (induced) drag, N per m/s of body-horizontal airspeed. 0.3 gives a 1.4 kg quad
    # a drag time constant of ~5 s, within the range reported for small multicopters.
    rotor_drag_n_per_mps: float = number(0.3, 0.0, MAX_ROTOR_DRAG_N_PER_MPS, note="N per m/s")

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("world", ConfigError))
        p, c, k = self.physics_rate_hz, self.control_rate_hz, self.controller.rate_hz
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
        lat_max, (alt_lo, alt_hi) = MAX_HOME_ABS_LAT_DEG, HOME_ALT_RANGE_M
        for name, lo, hi in (("lat_deg", -lat_max, lat_max), ("lon_deg", -180.0, 180.0), ("alt_m", alt_lo, alt_hi)):
            v = getattr(self.home, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ConfigError(f"world.home.{name} = {v!r}: must be in [{lo:g}, {hi:g}]")
        # The marker pad must lie on the ground patch the camera renders (bounding circle of the
        # turned pad inside the ground square), or the scene is a marker floating off the world.
        m, g = self.marker, self.ground
        reach = max(abs(m.centre_ne_m[0]), abs(m.centre_ne_m[1])) + m.pad_size_m / math.sqrt(2.0)
        if reach > g.size_m / 2:
            raise ConfigError(
                f"marker.pad_size_m = {m.pad_size_m!r} at marker.centre_ne_m = {list(m.centre_ne_m)}: the pad reaches "
                f"{reach:.3g} m from home but ground.size_m = {g.size_m!r} covers only {g.size_m / 2:g} m; "
                "shrink the marker or enlarge the ground"
            )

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
        check_kinematics(k, fdm.time_s)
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
            from mavsim.render import Scene

            self._scene = Scene(self.config.marker, self.config.ground)
        return self._scene

    def renderer(self, camera: CameraConfig | None = None):
        """A renderer for this world's scene; `camera` defaults to the world's camera."""
        from mavsim.render import CameraRenderer

        cam = camera or self.config.camera
        r = self._renderers.get(cam)
        if r is None:
            r = CameraRenderer(cam, self.scene)
            self._renderers[cam] = r
        return r

    def render(self, camera: CameraConfig | None = None, state: VehicleState | None = None) -> np.ndarray:
        s = state or self.state()
        return self.renderer(camera).render(s.pos_ned_m, s.quat_wxyz)
