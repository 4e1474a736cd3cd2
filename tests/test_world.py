"""The simulated world: hover, velocity tracking, frames, ground contact, determinism, config errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavsim.controller import ControllerConfig
from mavsim.flight_controller import Frame, LandStage, Primitive, VelocitySetpoint
from mavsim.wind import WindConfig
from mavsim.world import World, WorldConfig


@pytest.fixture(scope="module")
def world() -> World:
    return World(WorldConfig(), seed=0)


def _spawn(world: World, alt_m: float = 2.8, yaw_rad: float = 0.0) -> None:
    world.reset(seed=0, pos_ned_m=np.array([0.0, 0.0, -alt_m]), yaw_rad=yaw_rad, airborne=True, settle_s=0.5)


def test_hover_holds_altitude_and_position_for_10s(world: World) -> None:
    _spawn(world)
    start = world.state().pos_ned_m.copy()
    alts, horiz = [], []
    for _ in range(10 * world.config.controller.rate_hz):
        world.controller_step()
        s = world.state()
        alts.append(s.altitude_m)
        horiz.append(np.linalg.norm(s.pos_ned_m[:2] - start[:2]))
    assert max(abs(a - 2.8) for a in alts) <= 0.05
    assert max(horiz) <= 0.05
    assert world.time_s > 10.0


def test_body_x_velocity_step_tracks_and_pitches_forward(world: World) -> None:
    _spawn(world)
    pitches = []
    world.fc.set_velocity(VelocitySetpoint(0.15, 0.0, 0.0, Frame.BODY))
    for _ in range(world.config.controller.rate_hz):  # 1 s
        world.controller_step()
        pitches.append(world.state().euler_rpy_rad[1])
    v = world.state().vel_ned_mps
    assert abs(v[0] - 0.15) <= 0.015, v
    assert abs(v[1]) < 0.01
    # accelerating forward (north, yaw 0) needs the nose down: negative pitch while accelerating
    assert min(pitches[:25]) < math.radians(-0.5)
    # and the inertia/swing the paper describes: the vehicle levels again once at speed
    assert abs(pitches[-1]) < abs(min(pitches))


@pytest.mark.parametrize("yaw_deg", [0.0, 45.0, 90.0, -135.0, 180.0])
def test_body_and_ned_setpoints_rotate_by_yaw(world: World, yaw_deg: float) -> None:
    yaw = math.radians(yaw_deg)
    _spawn(world, yaw_rad=yaw)
    for _ in range(30):  # 3 s at 10 Hz
        world.step_control(VelocitySetpoint(0.3, -0.2, 0.0, Frame.BODY))
    v_body = world.state().vel_ned_mps[:2]
    expected = np.array([math.cos(yaw) * 0.3 + math.sin(yaw) * 0.2, math.sin(yaw) * 0.3 - math.cos(yaw) * 0.2])
    assert np.allclose(v_body, expected, atol=0.03), (v_body, expected)
    yaw_err = (world.state().yaw_rad - yaw + math.pi) % (2 * math.pi) - math.pi
    assert abs(yaw_err) < math.radians(2)

    _spawn(world, yaw_rad=yaw)
    for _ in range(30):
        world.step_control(VelocitySetpoint(0.3, -0.2, 0.0, Frame.NED, yaw_rad=yaw))
    assert np.allclose(world.state().vel_ned_mps[:2], [0.3, -0.2], atol=0.03)


def test_descent_rate_is_tracked(world: World) -> None:
    _spawn(world)
    for _ in range(20):
        world.step_control(VelocitySetpoint(0.0, 0.0, 0.1))
    assert abs(world.state().vel_ned_mps[2] - 0.1) < 0.015


def test_ground_contact_stops_descent_and_reports_touchdown(world: World) -> None:
    _spawn(world, alt_m=1.0)
    for _ in range(80):
        world.step_control(VelocitySetpoint(0.0, 0.0, 0.3))
    s = world.state()
    assert world.touchdown is not None
    assert 0.0 < world.touchdown.vertical_speed_mps < 0.5
    assert world.touchdown.time_s > 2.0
    assert abs(s.altitude_m - world.fdm.rest_height_m) < 0.02  # resting on the gear, not sinking
    assert abs(s.vel_ned_mps[2]) < 0.02
    assert s.on_ground


def test_land_primitive_detects_landing_and_disarms(world: World) -> None:
    _spawn(world, alt_m=1.5)
    world.fc.land()
    for _ in range(12 * world.config.controller.rate_hz):
        world.controller_step()
        if not world.fc.armed:
            break
    assert world.fc.land_stage == LandStage.LANDED
    assert not world.fc.armed
    assert world.fc.events[-2:] == ["landed", "disarmed"]
    assert world.fc.primitive is Primitive.IDLE


def test_a_landing_vehicle_does_not_roll_on_in_gusty_wind() -> None:
    """Skids, not wheels: after an AUTO.LAND touchdown in 1 m/s wind with 0.3 m/s gusts the F450 stays
    where it touched down until it disarms. The wheel's BOGEY gear (2 % rolling friction) let it roll
    on like a cart: 0.2-0.45 m between contact and disarm on the `wind` suite's gusty episodes."""
    moved = []
    for seed in (1, 2, 3):
        w = World(WorldConfig(wind=WindConfig(speed_mps=1.0, from_deg=60.0 * seed, gust_std_mps=0.3)), seed=seed)
        w.reset(seed, np.array([0.0, 0.0, -0.5]), 0.0, airborne=True, settle_s=1.0)
        w.fc.land()
        contact = None
        for _ in range(50 * 10):
            w.controller_step()
            if contact is None and w.fdm.on_ground():
                contact = w.state().pos_ned_m.copy()
            if not w.fc.armed:
                break
        assert contact is not None and not w.fc.armed, "no touchdown and auto-disarm within 10 s"
        moved.append(float(np.hypot(*(w.state().pos_ned_m - contact)[:2])))
    assert max(moved) < 0.1, moved  # skids 1.7-4.2 cm (settling on the springs); wheels rolled 0.6 m on seed 3


def test_takeoff_then_hold_and_disarm_in_air_refused(world: World) -> None:
    world.reset(seed=0)
    world.fc.arm()
    world.fc.takeoff(2.8)
    for _ in range(8 * world.config.controller.rate_hz):
        world.controller_step()
    assert world.fc.primitive is Primitive.HOLD
    assert abs(world.state().altitude_m - 2.8) < 0.1
    assert world.fc.disarm() is False and world.fc.armed
    assert world.fc.disarm(force=True) is True and not world.fc.armed


def test_wind_pushes_the_vehicle_and_is_seeded() -> None:
    cfg = WorldConfig(wind=WindConfig(speed_mps=1.0, from_deg=270.0, gust_std_mps=0.3))  # from the west
    a, b = World(cfg, seed=5), World(cfg, seed=5)
    traj = []
    for w in (a, b):
        w.reset(seed=5, pos_ned_m=np.array([0.0, 0.0, -2.8]), airborne=True, settle_s=0.0)
        w.fc.set_velocity(VelocitySetpoint(0.0, 0.0, 0.0, Frame.NED))
        xs = []
        for _ in range(20):
            xs.append(w.step_control().pos_ned_m.copy())
        traj.append(np.array(xs))
    assert np.array_equal(traj[0], traj[1])
    # The velocity loop fights it through its integrator, but a west wind first pushes the
    # vehicle east through rotor drag: ~0.07 m/s of error, ~0.14 m in the first 2 s.
    assert traj[0][-1, 1] > 0.05
    calm = World(WorldConfig(), seed=5)
    calm.reset(seed=5, pos_ned_m=np.array([0.0, 0.0, -2.8]), airborne=True, settle_s=0.0)
    calm.fc.set_velocity(VelocitySetpoint(0.0, 0.0, 0.0, Frame.NED))
    for _ in range(20):
        end = calm.step_control().pos_ned_m
    assert abs(end[1]) < 0.1 * traj[0][-1, 1]


def test_same_seed_same_trajectory_and_different_seed_differs() -> None:
    cfg = WorldConfig(wind=WindConfig(speed_mps=0.5, gust_std_mps=0.4))

    def run(seed: int) -> np.ndarray:
        w = World(cfg, seed=seed)
        w.reset(seed=seed, pos_ned_m=np.array([0.2, -0.1, -2.8]), airborne=True, settle_s=0.5)
        out = []
        for i in range(30):
            s = w.step_control(VelocitySetpoint(0.15 * (i % 3 - 1), 0.15, 0.1))
            out.append(np.concatenate([s.pos_ned_m, s.vel_ned_mps, s.quat_wxyz]))
        return np.array(out)

    r1, r2, r3 = run(3), run(3), run(4)
    assert r1.tobytes() == r2.tobytes()
    assert not np.array_equal(r1, r3)


def test_non_finite_setpoint_is_refused(world: World) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        world.fc.set_velocity(VelocitySetpoint(float("nan"), 0.0, 0.0))


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: WorldConfig(physics_rate_hz=210), "physics_rate_hz"),
        (lambda: WorldConfig(physics_rate_hz=100), "physics_rate_hz"),
        (lambda: WorldConfig(control_rate_hz=20, controller=ControllerConfig(rate_hz=50)), "control_rate_hz"),
        (lambda: ControllerConfig(max_tilt_deg=-5), "max_tilt_deg"),
        (lambda: ControllerConfig(max_yaw_rate_deg_s=90), "max_yaw_rate_deg_s"),
        (lambda: WindConfig(speed_mps=float("nan")), "speed_mps"),
    ],
)
def test_bad_config_names_the_field(make, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        make()


def test_geodetic_round_trip_is_exact_to_micrometres() -> None:
    from mavsim.geodesy import GeodeticOrigin, geodetic_to_ned, ned_to_geodetic

    home = GeodeticOrigin(47.397742, 8.545594, 488.0)
    for p in ([0.0, 0.0, 0.0], [3.2, -7.1, -2.8], [-40.0, 25.0, -10.0]):
        lat, lon, alt = ned_to_geodetic(np.array(p), home.lat_deg, home.lon_deg, home.alt_m)
        assert np.allclose(geodetic_to_ned(lat, lon, alt, home), p, atol=1e-6)
    lat, _, alt = ned_to_geodetic(np.array([111.0, 0.0, -5.0]), home.lat_deg, home.lon_deg, home.alt_m)
    assert abs((lat - home.lat_deg) * 111_200 - 111.0) < 0.5  # ~111.2 km per degree of latitude here
    assert alt == pytest.approx(493.0)


def test_fdm_reads_once_per_physics_state_and_never_stale(world: World) -> None:
    """kinematics() / on_ground() are read once between two steps; a step or a reset always reads anew."""
    fdm = world.fdm

    def fresh() -> tuple:
        fdm._kin = fdm._wow = None  # the cache emptied by hand: what a read of JSBSim's properties gives now
        return fdm.kinematics(), fdm.on_ground()

    world.fc.set_velocity(VelocitySetpoint(0.5, 0.0, 0.3, frame=Frame.BODY))
    for _ in range(3):
        before = (fdm.kinematics(), fdm.on_ground())
        assert fdm.kinematics() is before[0]  # the second read is the first's
        world.step_control()
        after = (fdm.kinematics(), fdm.on_ground())
        assert after[0] != before[0] and after == fresh()
    fdm.reset(np.array([1.0, 2.0, -0.2]), 0.5)
    assert (fdm.kinematics(), fdm.on_ground()) == fresh() and abs(fdm.kinematics()[0] - 1.0) < 0.01
