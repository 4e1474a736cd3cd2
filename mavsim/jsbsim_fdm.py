"""JSBSim F450 quadrotor physics: the ONLY module that uses JSBSim's imperial property names.

We fly the F450 model that ships in the `jsbsim` wheel, loaded through a thin wrapper,
`mavsim/aircraft/mavland_f450.xml`: every component file is the wheel's own F450 file (linked
next to the wrapper in a per-process temporary aircraft folder), and the wrapper adds rotor
drag as two body-axis external forces (the F450 aero model has none, so wind barely moved it)
and declares the config format version JSBSim 1.3 reads (removing the "INCOMPATIBLE CFG FILE"
warning). Its flight-control XML already holds
the innermost loops a PX4 rate controller would run: body-rate PIDs and the quad-X motor
mixer, evaluated by JSBSim at the physics rate. Running them inside JSBSim (C++) rather than
in Python is what keeps a 200 Hz physics rate affordable for training. The rest of the
cascade (velocity -> acceleration -> attitude -> rate setpoints) lives in `mavsim.controller`.

Why the load output is silenced: JSBSim prints its banner and a model summary on load, and
the F450's shared IMU/baro/GPS sensor systems print "Failed to tie property" for their
malfunction properties (a known JSBSim quirk with sensor components; the FCS reads only the
gyro output, which ties fine). We redirect the C++ stdout/stderr around construction and
`load_model` only, check that every captured "Failed"/"Error"/"INCOMPATIBLE" line is one of the
known ones, and log anything else as a warning, so a real problem is never hidden.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import hashlib
import io
import logging
import math
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import jsbsim
import numpy as np

from mavsim.geodesy import GeodeticOrigin, ned_to_geodetic, radii_m
from mavsim.geometry import euler_to_quat
from mavsim.state import VehicleState

log = logging.getLogger(__name__)

FT = 0.3048  # metres per foot
LBF = 4.4482216152605  # newtons per pound-force
MODEL = "mavland_f450"
_WRAPPER_XML = Path(__file__).with_name("aircraft") / "mavland_f450.xml"
DEFAULT_ROTOR_DRAG_N_PER_MPS = 0.3
# F450 FlightControl.xml maps a normalised stick in [-1, 1] to a body-rate reference with gain 0.75.
_RATE_PER_STICK_RADPS = 0.75
MAX_BODY_RATE_RADPS = _RATE_PER_STICK_RADPS
_N_MOTORS = 4
# Lines that would signal a real problem; every other line is JSBSim's normal load summary.
_ALARM = re.compile(r"fail|error|incompatible|unpredictable|not found|cannot|could not", re.IGNORECASE)
_KNOWN_ALARM = re.compile(r"Failed to tie property fcs/(accel[xyz]|temp_c)/(malfunction/fail_(low|high|stuck)|randomseed)")

_LIBC = ctypes.CDLL(None)

def _fill_aircraft_dir(root: Path, src: Path) -> None:
    ac = root / MODEL
    ac.mkdir()
    for f in src.iterdir():
        if f.name != "F450.xml":
            (ac / f.name).symlink_to(f)
    (ac / f"{MODEL}.xml").symlink_to(_WRAPPER_XML.resolve())


@functools.lru_cache(maxsize=1)
def _aircraft_dir() -> str:
    """The aircraft folder JSBSim loads: the wrapper XML plus links to the wheel's F450 files.

    One shared folder per (wheel, wrapper) in the user's cache (`$XDG_CACHE_HOME/mavland`, else
    ~/.cache/mavland), created atomically (a rename), so no process leaves a folder behind, even
    when it is killed. Where the cache is not writable: a temp folder removed at exit (not after SIGKILL)."""
    src = Path(_jsbsim_root()) / "aircraft" / "F450"
    if not src.is_dir():
        raise RuntimeError(f"the jsbsim wheel has no F450 model at {src}; reinstall jsbsim (pip install 'jsbsim>=1.2,<1.4')")
    key = hashlib.sha256(f"{src.resolve()}|{_WRAPPER_XML.resolve()}|{jsbsim.__version__}".encode()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mavland"
    final = cache / f"aircraft-{key}"
    try:
        if not (final / MODEL / f"{MODEL}.xml").exists():
            cache.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=".aircraft-", dir=cache))
            _fill_aircraft_dir(tmp, src)
            try:
                os.rename(tmp, final)
            except OSError:  # another process created it first: use theirs
                shutil.rmtree(tmp, ignore_errors=True)
        return str(final)
    except OSError:
        root = Path(tempfile.mkdtemp(prefix="mavland-aircraft-"))
        atexit.register(shutil.rmtree, root, True)
        _fill_aircraft_dir(root, src)
        return str(root)


def _jsbsim_root() -> str:
    """JSBSim's data folder, beside the imported module: `jsbsim.get_default_root_dir()` searches only
    `site.getsitepackages()` and fails for a jsbsim found through PYTHONPATH, a .pth file or `pip --target`."""
    root = Path(jsbsim.__file__).resolve().parent
    return str(root) if (root / "aircraft").is_dir() else jsbsim.get_default_root_dir()


def _quiet_create(model: str) -> tuple[jsbsim.FGFDMExec, bool]:
    """Create the executive and load the model with C++ stdout/stderr captured (see module docstring)."""
    py_sink = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as sink:
        saved = [os.dup(1), os.dup(2)]
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            # Some builds route C++ output through Python's sys.stdout: capture that level too.
            with contextlib.redirect_stdout(py_sink), contextlib.redirect_stderr(py_sink):
                fdm = jsbsim.FGFDMExec(_jsbsim_root())
                fdm.set_debug_level(0)
                fdm.set_aircraft_path(_aircraft_dir())
                ok = fdm.load_model(model)
        finally:
            _LIBC.fflush(None)  # C stdio is buffered: flush into the sink before restoring the fds
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
        sink.seek(0)
        text = sink.read().decode("utf-8", "replace") + py_sink.getvalue()
    unexpected = [ln for ln in text.splitlines() if _ALARM.search(ln) and not _KNOWN_ALARM.search(ln)]
    if unexpected:
        log.warning("JSBSim printed while loading %s:\n%s", model, "\n".join(unexpected[:40]))
    return fdm, bool(ok)


class JSBSimQuad:
    """One F450 in JSBSim, stepped at a fixed physics rate, read and commanded in SI/NED."""

    def __init__(
        self,
        physics_rate_hz: int,
        origin: GeodeticOrigin | None = None,
        rotor_drag_n_per_mps: float = DEFAULT_ROTOR_DRAG_N_PER_MPS,
    ) -> None:
        self.physics_rate_hz = int(physics_rate_hz)
        self.rotor_drag_n_per_mps = float(rotor_drag_n_per_mps)
        self.dt_s = 1.0 / self.physics_rate_hz
        self.origin = origin = origin if origin is not None else GeodeticOrigin()
        self._fdm, ok = _quiet_create(MODEL)
        if not ok:
            raise RuntimeError(f"JSBSim could not load the {MODEL} model from {_jsbsim_root()}")
        self._fdm.set_dt(self.dt_s)
        lat0 = math.radians(origin.lat_deg)
        self._m_radius, self._n_radius = radii_m(lat0)
        self._cos_lat0 = math.cos(lat0)
        self._lat0_rad = lat0
        self._lon0_rad = math.radians(origin.lon_deg)
        self._motors_on = False
        self._get = self._fdm.get_property_value
        self._set = self._fdm.set_property_value
        # the per-period properties as property nodes: a lookup by name costs ~0.7-1 us, a node's own get/set ~0.1 us
        # (the same double either way); ~100 of them a decision step. Nodes live as long as the executive.
        self._node = self._fdm.get_property_manager().get_node
        g = self._getter
        self._get_psi, self._get_lon, self._get_lat, self._get_agl = (
            g("attitude/psi-rad"), g("position/long-gc-rad"), g("position/lat-geod-rad"), g("position/h-agl-ft"))
        self._get_vn, self._get_ve, self._get_vd = g("velocities/v-north-fps"), g("velocities/v-east-fps"), g("velocities/v-down-fps")
        self._get_phi, self._get_theta = g("attitude/phi-rad"), g("attitude/theta-rad")
        self._get_wow = tuple(g(f"contact/unit[{i}]/WOW") for i in range(3))
        self._get_u_aero, self._get_v_aero = g("velocities/u-aero-fps"), g("velocities/v-aero-fps")
        self._get_rates = tuple(g(f"velocities/{a}-rad_sec") for a in "pqr")
        self._get_fpilot = tuple(g(f"accelerations/a-pilot-{a}-ft_sec2") for a in "xyz")
        s = self._setter
        self._set_throttle, self._set_aileron, self._set_elevator, self._set_rudder = (
            s("fcs/throttle-cmd-norm"), s("fcs/aileron-cmd-norm"), s("fcs/elevator-cmd-norm"), s("fcs/rudder-cmd-norm"))
        self._set_drag_x = s("external_reactions/rotor_drag_x/magnitude")
        self._set_drag_y = s("external_reactions/rotor_drag_y/magnitude")
        self._set_wind = tuple(s(f"atmosphere/wind-{a}-fps") for a in ("north", "east", "down"))
        # kinematics() and on_ground() of the current physics state, read once: the cascade and the world both ask
        # between two steps (cleared by step() and reset(), the only calls that move the state)
        self._kin: tuple[float, ...] | None = None
        self._wow: bool | None = None
        self.reset(np.array([0.0, 0.0, -0.2]), 0.0)

    def _property(self, name: str):
        node = self._node(name, False)
        if node is None:
            raise RuntimeError(f"the {MODEL} model has no property {name}")
        return node

    def _getter(self, name: str):
        return self._property(name).get_double_value

    def _setter(self, name: str):
        return self._property(name).set_double_value

    # ------------------------------------------------------------------ set-up
    def reset(
        self,
        pos_ned_m: np.ndarray,
        yaw_rad: float,
        vel_ned_mps: np.ndarray | None = None,
        spin_up_throttle: float | None = None,
    ) -> None:
        """Place the vehicle; motors off. A pose below the gear height is lifted onto the gear.

        With `spin_up_throttle`, the motors are first run up to that throttle and the vehicle is
        then put back at the initial condition with its propellers turning (JSBSim's `run_ic`
        keeps engine state), so an airborne spawn starts in hover instead of free fall.
        """
        f = self._set
        lat, lon, _ = ned_to_geodetic(pos_ned_m, self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m)
        f("ic/terrain-elevation-ft", self.origin.alt_m / FT)
        f("ic/lat-geod-deg", lat)
        f("ic/long-gc-deg", lon)
        f("ic/h-agl-ft", max(float(-pos_ned_m[2]), self.rest_height_m) / FT)
        f("ic/psi-true-deg", math.degrees(yaw_rad))
        f("ic/phi-deg", 0.0)
        f("ic/theta-deg", 0.0)
        v = np.zeros(3) if vel_ned_mps is None else np.asarray(vel_ned_mps, dtype=float)
        f("ic/vn-fps", v[0] / FT)
        f("ic/ve-fps", v[1] / FT)
        f("ic/vd-fps", v[2] / FT)
        f("ic/p-rad_sec", 0.0)
        f("ic/q-rad_sec", 0.0)
        f("ic/r-rad_sec", 0.0)
        self._fdm.reset_to_initial_conditions(0)
        self._kin = self._wow = None
        for i in range(_N_MOTORS):
            f(f"propulsion/engine[{i}]/set-running", 1)
        self.set_wind_ned_mps(np.zeros(3))
        f("external_reactions/rotor_drag_x/magnitude", 0.0)
        f("external_reactions/rotor_drag_y/magnitude", 0.0)
        self.set_motors_enabled(False)
        if spin_up_throttle is not None:
            self.set_motors_enabled(True)
            self.command(spin_up_throttle, 0.0, 0.0, 0.0)
            self.step(int(0.6 * self.physics_rate_hz))
            self._fdm.run_ic()
            self._kin = self._wow = None

    @property
    def rest_height_m(self) -> float:
        """Height of the CG above ground when resting on the gear (gear points 0.1524 m below CG)."""
        return 0.1524

    # ---------------------------------------------------------------- commands
    def set_motors_enabled(self, enabled: bool) -> None:
        """Disabled = motors stopped and the rate loops disengaged (no integrator wind-up on the ground)."""
        self._motors_on = bool(enabled)
        self._set("fcs/ScasEngage", 1.0 if enabled else 0.0)
        if not enabled:
            self.command(0.0, 0.0, 0.0, 0.0)

    def command(self, throttle_norm: float, roll_rate_radps: float, pitch_rate_radps: float, yaw_rate_radps: float) -> None:
        """Collective throttle [0, 1] and body-rate setpoints for JSBSim's rate loops and mixer."""
        if not self._motors_on:
            throttle_norm = roll_rate_radps = pitch_rate_radps = yaw_rate_radps = 0.0
        k = 1.0 / _RATE_PER_STICK_RADPS
        self._set_throttle(min(1.0, max(0.0, throttle_norm)))
        self._set_aileron(min(1.0, max(-1.0, roll_rate_radps * k)))
        self._set_elevator(min(1.0, max(-1.0, pitch_rate_radps * k)))
        self._set_rudder(min(1.0, max(-1.0, yaw_rate_radps * k)))

    def set_wind_ned_mps(self, wind_ned_mps: np.ndarray) -> None:
        for set_fps, v in zip(self._set_wind, wind_ned_mps):
            set_fps(float(v) / FT)

    def update_rotor_drag(self) -> None:
        """Set the rotor-drag forces from the body-frame airspeed (wind included): F = -k v_air.

        Linear induced drag of the rotor plane, the dominant horizontal drag of a multicopter at
        low speed. Called once per controller period; the force time constant (m / k ~ 5 s) is
        far slower than that period.
        """
        k = self.rotor_drag_n_per_mps / LBF * FT  # lbf per ft/s
        self._set_drag_x(-k * self._get_u_aero())
        self._set_drag_y(-k * self._get_v_aero())

    # -------------------------------------------------------------------- step
    def step(self, n: int = 1) -> None:
        self._kin = self._wow = None
        run = self._fdm.run
        for _ in range(n):
            run()

    # ------------------------------------------------------------------- state
    @property
    def time_s(self) -> float:
        return float(self._fdm.get_sim_time())

    def kinematics(self) -> tuple[float, ...]:
        """(north, east, down, vn, ve, vd, roll, pitch, yaw) as plain floats: the controller's fast path.

        Yaw is wrapped to [-pi, pi) (JSBSim reports psi in [0, 2 pi)).
        """
        if self._kin is not None:
            return self._kin
        psi = self._get_psi()
        dlon = self._get_lon() - self._lon0_rad
        if dlon >= math.pi or dlon < -math.pi:  # crossed the antimeridian: JSBSim wraps the longitude
            dlon = (dlon + math.pi) % (2.0 * math.pi) - math.pi
        self._kin = (
            (self._get_lat() - self._lat0_rad) * self._m_radius,
            dlon * self._n_radius * self._cos_lat0,
            -self._get_agl() * FT,
            self._get_vn() * FT,
            self._get_ve() * FT,
            self._get_vd() * FT,
            self._get_phi(),
            self._get_theta(),
            psi - 2.0 * math.pi if psi >= math.pi else psi,
        )
        return self._kin

    def on_ground(self) -> bool:
        if self._wow is None:
            # the skids are STRUCTURE contacts (mavsim/aircraft/mavland_f450.xml): JSBSim lists them under contact/
            w0, w1, w2 = self._get_wow
            self._wow = w0() > 0.5 or w1() > 0.5 or w2() > 0.5
        return self._wow

    def state(self) -> VehicleState:
        n, e, d, vn, ve, vd, roll, pitch, yaw = self.kinematics()
        return VehicleState(
            time_s=float(self._fdm.get_sim_time()),
            pos_ned_m=np.array([n, e, d]),
            vel_ned_mps=np.array([vn, ve, vd]),
            quat_wxyz=euler_to_quat(roll, pitch, yaw),
            rates_body_radps=np.array([get() for get in self._get_rates]),
            euler_rpy_rad=np.array([roll, pitch, yaw]),
            on_ground=self.on_ground(),
            specific_force_body_mps2=np.array([get() for get in self._get_fpilot]) * FT,
        )
