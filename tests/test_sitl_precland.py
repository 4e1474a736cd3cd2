"""Precision landing in the SITL, driven by a pymavlink-only client (no mavland code in the client path).

The client does what a vision companion such as vision_landing does: it streams LANDING_TARGET
computed from the known marker position and the vehicle's telemetry, and asks the autopilot to
land precisely (MAV_CMD_NAV_LAND param2 = 2, or the AUTO.PRECLAND mode). Each test flies its own
SITL (a fresh instance from `tests/sitl_instances.py`) from a start 1.2 m north and
0.9 m east of the marker, over real MAVLink on 127.0.0.1.
"""

from __future__ import annotations

import math
import os
import struct
import time

os.environ.setdefault("MAVLINK20", "1")
import numpy as np
import pytest
from pymavlink import mavutil
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import px4_ports
from sitl.harness import LinkListener, SitlProcess

SPEED = 5.0
MARKER_NE = (1.2, 0.9)  # the vehicle starts at the origin
PRECLAND_CUSTOM_MODE = (4 << 16) | (9 << 24)  # PX4 AUTO.PRECLAND (main 4, sub 9)
MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE, MAV_CMD_ARM = 21, 22, 176, 400
pytestmark = pytest.mark.timeout(120)


class Client:
    """A bare pymavlink GCS/companion on the SITL's API link."""

    def __init__(self, instance: int) -> None:
        self.sysid = instance + 1
        self.mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4_ports(instance).api_remote}", source_system=255,
                                              source_component=191, dialect="common")
        assert self.mav.wait_heartbeat(timeout=10) is not None
        self.pos = self.att = None
        self.texts: list[str] = []
        self.modes: set[int] = set()
        self.armed = False
        self.max_alt_m = 0.0

    def pump(self, timeout_s: float = 0.0) -> None:
        """Read everything pending (blocking up to `timeout_s` for the first message)."""
        m = self.mav.recv_match(blocking=timeout_s > 0, timeout=timeout_s or None)
        while m is not None:
            self._note(m)
            m = self.mav.recv_match(blocking=False)

    def _note(self, m) -> None:
        t = m.get_type()
        if t == "LOCAL_POSITION_NED":
            self.pos = m
            self.max_alt_m = max(self.max_alt_m, -m.z)
        elif t == "ATTITUDE":
            self.att = m
        elif t == "STATUSTEXT":
            self.texts.append(m.text)
        elif t == "HEARTBEAT" and m.get_srcSystem() == self.sysid:
            self.modes.add(m.custom_mode)
            self.armed = bool(m.base_mode & 128)

    def command(self, cmd: int, *params: float) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            a = self.mav.recv_match(blocking=True, timeout=0.2)
            if a is None:
                continue
            self._note(a)
            if a.get_type() == "COMMAND_ACK" and a.command == cmd:
                return a.result
        return None

    def param(self, name: str, value: float | None = None, int32: bool = False) -> float:
        """PARAM_SET (if `value`) or PARAM_REQUEST_READ; the PARAM_VALUE that comes back (INT32 decoded)."""
        if value is None:
            self.mav.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
        else:
            raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int32 else float(value)
            self.mav.mav.param_set_send(self.sysid, 1, name.encode(), raw, 6 if int32 else 9)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            m = self.mav.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            self._note(m)
            if m.get_type() == "PARAM_VALUE" and m.param_id == name:
                return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0]) if m.param_type == 6 else m.param_value
        raise AssertionError(f"no PARAM_VALUE for {name}")

    def take_off(self) -> None:
        assert self.command(MAV_CMD_ARM, 1) == 0
        assert self.command(MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == 0
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (self.pos is not None and -self.pos.z > 2.4 and abs(self.pos.vz) < 0.1):
            self.pump(0.1)
        assert self.pos is not None and -self.pos.z > 2.4, "take-off did not reach 2.4 m"

    # ------------------------------------------------------------ LANDING_TARGET forms
    def send_local_ned(self) -> None:
        """Position form: the marker in MAV_FRAME_LOCAL_NED, position_valid = 1 (PX4's position form)."""
        self.mav.mav.landing_target_send(int(time.monotonic() * 1e6), 0, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                                         0.0, 0.0, 0.0, 0.0, 0.0, MARKER_NE[0], MARKER_NE[1], 0.0,
                                         [1.0, 0.0, 0.0, 0.0], 2, 1)

    def send_angles(self) -> None:
        """Angle form (PX4 irlock / ArduPilot): angle_x right, angle_y back of a down camera, line-of-sight distance."""
        p, a = self.pos, self.att
        rel_ned = np.array([MARKER_NE[0] - p.x, MARKER_NE[1] - p.y, 0.0 - p.z])
        cr, sr, cp, sp, cy, sy = (f(v) for v in (a.roll, a.pitch, a.yaw) for f in (math.cos, math.sin))
        # body->NED = Rz(yaw) Ry(pitch) Rx(roll); NED->body is its transpose
        r = np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                      [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                      [-sp, sr * cp, cr * cp]])
        fwd, right, down = r.T @ rel_ned
        self.mav.mav.landing_target_send(int(time.monotonic() * 1e6), 0, mavutil.mavlink.MAV_FRAME_BODY_FRD,
                                         math.atan2(right, down), math.atan2(-fwd, down), float(np.linalg.norm(rel_ned)),
                                         0.0, 0.0)

    def fly(self, send, stream_for_s: float | None = None, timeout_s: float = 60.0, visible=None) -> None:
        """Stream LANDING_TARGET at 20 Hz wall (4 Hz sim at x5) with `send` until disarmed: always, for the first
        `stream_for_s` wall seconds, or while `visible(client, wall_s_since_start)`."""
        t0 = time.monotonic()
        if visible is None:
            visible = (lambda c, t: True) if stream_for_s is None else (lambda c, t: t < stream_for_s)
        while time.monotonic() - t0 < timeout_s:
            self.pump(0.05)
            if visible(self, time.monotonic() - t0):
                if self.pos is not None and self.att is not None:
                    send()
            if not self.armed and time.monotonic() - t0 > 1.0:
                return
        raise AssertionError(f"still armed after {timeout_s} s wall; texts: {self.texts[-10:]}")

    def touchdown_error_m(self) -> float:
        self.pump(0.3)
        return math.hypot(self.pos.x - MARKER_NE[0], self.pos.y - MARKER_NE[1])

    def close(self) -> None:
        self.mav.close()


@pytest.fixture
def sitl(request):
    instance = next_instance()
    with SitlProcess("--marker-ne", str(MARKER_NE[0]), str(MARKER_NE[1]), instance=instance, speed=SPEED) as p:
        c = Client(instance)
        yield p, c
        c.close()


def states(c: Client) -> list[str]:
    return [t.split(" (")[0].removeprefix("Precland: ") for t in c.texts if t.startswith("Precland: ")]


@pytest.mark.parametrize("sitl", [0], indirect=True)
def test_local_ned_target_lands_within_10_cm(sitl):
    p, c = sitl
    gt = px4_ports(p.instance)
    with LinkListener(gt.gt_remote, keep=("LANDING_TARGET",)) as echo:
        c.take_off()
        assert c.command(MAV_CMD_NAV_LAND, 0, 2) == 0  # param2 = 2: precision landing required
        c.fly(c.send_local_ned)
        err = c.touchdown_error_m()
        assert err < 0.10, (err, c.texts[-10:])
        assert PRECLAND_CUSTOM_MODE in c.modes
        assert states(c) == ["start", "horizontal approach", "descend above target", "done"], c.texts
        # the estimator's state on the ground-truth (debug) link
        valid = [m for _, m in echo.samples["LANDING_TARGET"] if m.position_valid]
        assert valid and math.hypot(valid[-1].x - MARKER_NE[0], valid[-1].y - MARKER_NE[1]) < 0.01
    assert c.param("PLD_HACC_RAD") == pytest.approx(0.2) and c.param("LTEST_ACC_UNC") == pytest.approx(10.0)
    assert c.param("PLD_MAX_SRCH") == 3 and c.param("LTEST_MODE") == 0


@pytest.mark.parametrize("sitl", [1], indirect=True)
def test_body_frame_angle_target_lands_within_10_cm(sitl):
    _, c = sitl
    c.take_off()
    assert c.command(MAV_CMD_DO_SET_MODE, 1, 4, 9) == 0  # AUTO.PRECLAND (custom main 4, sub 9)
    c.fly(c.send_angles)
    err = c.touchdown_error_m()
    assert err < 0.10, (err, c.texts[-10:])
    assert states(c) == ["start", "horizontal approach", "descend above target", "done"], c.texts


@pytest.mark.parametrize("sitl", [2], indirect=True)
def test_lost_target_searches_then_lands_normally(sitl):
    _, c = sitl
    # shorter PX4 limits, set over MAVLink (and read back): 1 s target timeout, search at 4.5 m for 4 s, one search
    assert c.param("PLD_BTOUT", 1.0) == pytest.approx(1.0)
    assert c.param("PLD_SRCH_ALT", 4.5) == pytest.approx(4.5)
    assert c.param("PLD_SRCH_TOUT", 4.0) == pytest.approx(4.0)
    assert c.param("PLD_MAX_SRCH", 1, int32=True) == 1
    assert c.param("PLD_MAX_SRCH", 101, int32=True) == 1  # out of PX4's range: refused, unchanged
    c.take_off()
    assert c.command(MAV_CMD_NAV_LAND, 0, 2) == 0
    c.fly(c.send_local_ned, stream_for_s=0.2)  # a glimpse of the target, then nothing
    s = states(c)
    assert s[:3] == ["start", "horizontal approach", "start"], c.texts
    assert "search" in s and s[-2:] == ["fallback", "done"], c.texts
    assert any("search timed out" in t for t in c.texts), c.texts
    assert c.max_alt_m > 4.0  # the search climb (take-off altitude 2.5 m)
    # opportunistic without a target: a normal landing at once
    c.texts.clear()
    c.take_off()
    assert c.command(MAV_CMD_NAV_LAND, 0, 1) == 0
    c.fly(lambda: None)
    assert states(c) == ["start", "fallback", "done"], c.texts



@pytest.mark.parametrize("sitl", [3], indirect=True)
def test_lost_target_found_again_by_the_search_lands_within_10_cm(sitl):
    _, c = sitl
    assert c.param("PLD_BTOUT", 1.0) == pytest.approx(1.0)
    assert c.param("PLD_SRCH_ALT", 4.5) == pytest.approx(4.5)
    c.take_off()
    assert c.command(MAV_CMD_NAV_LAND, 0, 2) == 0
    # a glimpse, then nothing until the search climb has passed 3.5 m (the marker "comes back into view")
    c.fly(c.send_local_ned, visible=lambda cl, t: t < 0.2 or cl.max_alt_m > 3.5)
    assert states(c) == ["start", "horizontal approach", "start", "search", "horizontal approach",
                         "descend above target", "done"], c.texts
    err = c.touchdown_error_m()
    assert err < 0.10 and 3.5 < c.max_alt_m < 4.6, (err, c.max_alt_m, c.texts[-10:])

# ------------------------------------------------------------------ the estimator alone (no SITL)
def _estimator():
    from mavsim.world import WorldConfig
    from sitl.mavlink_params import ParamStore, default_params
    from sitl.precland import LandingTargetEstimator

    params = ParamStore(default_params(WorldConfig(), 1.0, 4, 1))
    return LandingTargetEstimator(params), params


def _lt(**kw):
    import types

    base = dict(position_valid=0, frame=12, x=0.0, y=0.0, z=0.0, angle_x=0.0, angle_y=0.0, distance=0.0)
    return types.SimpleNamespace(**{**base, **kw})


def test_estimator_measurement_forms():
    from mavsim.geometry import euler_to_quat, quat_to_rotmat_rows

    est, _ = _estimator()
    yaw = math.radians(90)  # nose east: body forward = east, body right = south
    kin = (1.0, 2.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw)
    rot = quat_to_rotmat_rows(euler_to_quat(0.0, 0.0, yaw))
    got = est.measurement_ned(_lt(position_valid=1, frame=1, x=5.0, y=6.0, z=0.0), kin, rot)
    assert got[0] == (5.0, 6.0, 0.0) and got[1] == pytest.approx(3.0)
    got = est.measurement_ned(_lt(position_valid=1, frame=7, x=0.5, y=-0.5, z=3.0), kin, rot)
    assert got[0] == pytest.approx((1.5, 1.5, 0.0))
    got = est.measurement_ned(_lt(position_valid=1, frame=12, x=1.0, y=0.5, z=3.0), kin, rot)  # 1 m ahead, 0.5 right
    assert got[0] == pytest.approx((0.5, 3.0, 0.0))
    # angle form: target 1 m ahead and 0.5 m right of a vehicle 3 m up; with distance, then from the height
    ax, ay = math.atan2(0.5, 3.0), math.atan2(-1.0, 3.0)
    for dist in (math.sqrt(1.0 + 0.25 + 9.0), 0.0, float("nan")):
        got = est.measurement_ned(_lt(angle_x=ax, angle_y=ay, distance=dist), kin, rot)
        assert got[0] == pytest.approx((0.5, 3.0, 0.0), abs=1e-9), dist
    assert "frame 9 unsupported" in est.measurement_ned(_lt(position_valid=1, frame=9), kin, rot)
    assert "not finite" in est.measurement_ned(_lt(angle_x=float("inf")), kin, rot)
    assert "does not point down" in est.measurement_ned(_lt(angle_x=1.5), kin, quat_to_rotmat_rows(euler_to_quat(-1.2, 0.0, 0.0)))  # rolled left: right is up


def test_estimator_gate_timeout_and_stationary_mode():
    from mavsim.geometry import euler_to_quat, quat_to_rotmat_rows

    est, params = _estimator()
    kin = (0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rot = quat_to_rotmat_rows(euler_to_quat(0.0, 0.0, 0.0))
    t = 0.0
    for _ in range(20):  # 2 s of a target at (1, 1) at 10 Hz
        t += 0.1
        est.predict(t)
        assert est.handle(_lt(position_valid=1, frame=1, x=1.0, y=1.0), t, kin, rot) is None
    assert est.pose.n_m == pytest.approx(1.0) and est.fused == 20
    assert est.handle(_lt(position_valid=1, frame=1, x=4.0, y=1.0), t + 0.1, kin, rot) is None  # a 3 m jump
    assert est.rejected == 1 and est.pose.n_m == pytest.approx(1.0)  # gated out (chi-square 3.84)
    est.predict(t + 2.2)  # 2 s without a fused measurement: reset (PX4's estimator timeout)
    assert not est.initialized and est.resets == 1
    assert est.handle(_lt(position_valid=1, frame=1, x=4.0, y=1.0), t + 2.3, kin, rot) is None
    assert est.pose.n_m == pytest.approx(4.0)  # re-initialised on the new position
    assert params.set("LTEST_MODE", 1.0)[0]
    for i in range(10):
        est.predict(t + 2.4 + 0.1 * i)
        est.handle(_lt(position_valid=1, frame=1, x=4.0 + 0.05 * i, y=1.0), t + 2.4 + 0.1 * i, kin, rot)
    assert est.pose.vn_mps == 0.0  # stationary: no velocity state


def test_estimator_target_yaw_from_q():
    from sitl.precland import LandingTargetEstimator

    yaw = math.radians(60)
    q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    got = LandingTargetEstimator.target_yaw(_lt(position_valid=1, frame=1, q=q), math.radians(30))
    assert got == pytest.approx(yaw)  # LOCAL_NED: the quaternion is NED-aligned
    got = LandingTargetEstimator.target_yaw(_lt(position_valid=1, frame=12, q=q), math.radians(150))
    assert got == pytest.approx(math.radians(-150))  # BODY_FRD: relative to the nose (60 + 150 = 210 = -150)
    for bad in ([0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, float("nan")], [2.0, 0.0, 0.0, 0.0]):
        assert LandingTargetEstimator.target_yaw(_lt(position_valid=1, frame=1, q=bad), 0.0) is None, bad
    assert LandingTargetEstimator.target_yaw(_lt(position_valid=0, q=q), 0.0) is None  # angle form: no orientation
    assert LandingTargetEstimator.target_yaw(_lt(position_valid=1, frame=1), 0.0) is None  # no q at all


@pytest.mark.parametrize("sitl", [4], indirect=True)
def test_moving_target_followed_and_yaw_aligned(sitl):
    """PLD_FOLLOW and PLD_YAW_ALIGN (the emulator's, off by default): a target driving north at 0.3 m/s (sim time)
    with a heading of 60 deg in LANDING_TARGET.q is landed on where it is at touchdown, at its heading."""
    _, c = sitl
    assert c.param("PLD_FOLLOW") == 0 and c.param("PLD_YAW_ALIGN") == 0  # off by default, as a stock autopilot
    assert c.param("PLD_FOLLOW", 1, int32=True) == 1
    assert c.param("PLD_YAW_ALIGN", 1, int32=True) == 1
    v, yaw = 0.3, math.radians(60)
    q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]

    def target_ne() -> tuple[float, float]:
        t = c.pos.time_boot_ms / 1e3  # the SITL's sim clock
        return MARKER_NE[0] + v * (t - t0[0]), MARKER_NE[1]

    at_touchdown: list[tuple[float, float]] = []  # (error m, heading error deg) when the CG first comes down to 0.2 m

    def send() -> None:
        n, e = target_ne()
        c.mav.mav.landing_target_send(int(time.monotonic() * 1e6), 0, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                                      0.0, 0.0, 0.0, 0.0, 0.0, n, e, 0.0, q, 2, 1)
        if not at_touchdown and -c.pos.z < 0.2:  # the target drives on after touchdown: measure it there
            at_touchdown.append((math.hypot(c.pos.x - n, c.pos.y - e),
                                 math.degrees((c.att.yaw - yaw + math.pi) % (2 * math.pi) - math.pi)))

    c.take_off()
    t0 = [c.pos.time_boot_ms / 1e3]
    assert c.command(MAV_CMD_NAV_LAND, 0, 2) == 0
    c.fly(send)
    assert at_touchdown, c.texts[-10:]
    (err, heading_err), = at_touchdown
    assert err < 0.10 and abs(heading_err) < 3.0, (err, heading_err, c.texts[-10:])
    assert states(c)[-2:] == ["descend above target", "done"], c.texts
