"""A moving, turning pad (`mavsim.pad_motion`): its kinematics, the pad-frame transform every camera and rule uses,
the env's rules and touchdown against the pad where it is, the suites, and the companion's sim camera through the
SITL."""

from __future__ import annotations

import dataclasses
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavland.evaluate import PolicySource, evaluate
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.suites import load_suite
from mavsim.pad_motion import PadMotion, to_pad_frame

ROOT = Path(__file__).resolve().parents[1]


def test_each_kind_moves_as_its_parameters_say():
    line = PadMotion("line", 0.3, 90.0)
    assert line.displacement(10.0) == pytest.approx((0.0, 3.0, 0.0), abs=1e-9)  # east at 0.3 m/s
    circle = PadMotion("circle", 0.3, 0.0, radius_m=2.0)
    quarter = (math.pi / 2) * 2.0 / 0.3  # a quarter of the circle: angle = speed * t / radius
    n, e, _ = circle.displacement(quarter)
    assert (n, e) == pytest.approx((2.0, 2.0), abs=1e-9)  # north first, turning right (east)
    assert circle.velocity(0.0) == pytest.approx((0.3, 0.0), abs=1e-6)
    walk = PadMotion("walk", 0.3, seed=4)
    v = np.array([walk.velocity(t) for t in np.arange(0.0, 600.0, 0.5)])
    assert math.sqrt((v**2).sum(axis=1).mean()) == pytest.approx(0.3, rel=0.35)  # rms speed
    assert walk.displacement(12.3) == PadMotion("walk", 0.3, seed=4).displacement(12.3)  # deterministic
    turn = PadMotion(yaw_rate_dps=10.0, yaw_deg=30.0)
    assert turn.displacement(3.0) == pytest.approx((0.0, 0.0, math.radians(60.0)))
    assert not PadMotion().moves and PadMotion(yaw_deg=5.0).moves
    with pytest.raises(ConfigError, match="pad_motion.kind"):
        PadMotion("zigzag")
    with pytest.raises(ConfigError, match="pad_motion.speed_mps"):
        PadMotion("line", 9.0)
    with pytest.raises(ValueError, match="drawn per episode"):
        PadMotion("line", 0.1, None).displacement(1.0)


def test_a_vehicle_carried_with_the_pad_sees_it_still():
    m = PadMotion("line", 0.3, 45.0, yaw_rate_dps=10.0)
    p, c = np.array([0.2, 0.1, -2.0]), (1.0, -0.5)
    for t in (0.0, 4.0, 9.5):
        dn, de, dy = m.displacement(t)
        cs, sn = math.cos(dy), math.sin(dy)
        pw = np.array([c[0] + dn + cs * (p[0] - c[0]) - sn * (p[1] - c[1]),
                       c[1] + de + sn * (p[0] - c[0]) + cs * (p[1] - c[1]), p[2]])
        qw = np.array([math.cos(dy / 2), 0.0, 0.0, math.sin(dy / 2)])
        pr, qr = to_pad_frame(pw, qw, t, c, m)
        assert np.allclose(pr, p) and np.allclose(qr, [1.0, 0.0, 0.0, 0.0])
    still = PadMotion()
    pos, quat = np.array([1.0, 2.0, -3.0]), np.array([1.0, 0.0, 0.0, 0.0])
    got = to_pad_frame(pos, quat, 5.0, c, still)
    assert got[0] is pos and got[1] is quat  # a still pad changes nothing: every still episode stays as it was


def test_the_env_follows_the_pad_and_measures_touchdown_against_it():
    base = LandingEnvConfig.randomized()
    cfg = base.replace(world=base.world.replace(pad_motion=PadMotion("line", 0.1, 0.0)))
    r = evaluate(PolicySource("controller", "oracle"), cfg, episodes=3, seed=5, progress=False, keep_episodes=True)
    assert r["success_rate"] == 1.0  # the oracle, told the pad's velocity, follows it (0.1 m/s < the 0.15 m/s steps)
    for e in r["episodes_detail"]:
        assert math.hypot(*e["touchdown_offset_ne_m"]) == pytest.approx(e["touchdown_error_m"])
        assert e["touchdown_error_m"] < 0.05 and e["heading_error_deg"] is not None
    env = LandingEnv(cfg)
    env.reset(seed=1)
    for _ in range(50):
        env.step(4)
    t = float(env.state.time_s) - env._t0
    assert env.marker_centre_ne_m[0] == pytest.approx(cfg.world.marker.centre_ne_m[0] + 0.1 * t, abs=1e-9)
    assert env.pad_velocity_ne_mps == pytest.approx((0.1, 0.0), abs=1e-6)
    fast = base.replace(world=base.world.replace(pad_motion=PadMotion("line", 0.3, 0.0)))
    r = evaluate(PolicySource("controller", "oracle"), fast, episodes=3, seed=5, progress=False)
    assert r["success_rate"] == 0.0  # the paper's +-0.15 m/s cannot outrun a 0.3 m/s pad, not even knowing it


def test_the_suites_draw_headings_per_episode_and_record_heading_errors():
    moving, yaw = load_suite("moving"), load_suite("yaw")
    assert [c.name for c in moving.conditions] == ["line-0.1", "line-0.3", "line-0.5", "circle-0.3", "walk-0.3"]
    assert moving.conditions[0].env_config.world.pad_motion.heading_deg is None  # "random": drawn per episode
    env = LandingEnv(yaw.conditions[0].env_config)  # the pad still, turned uniformly
    yaws = set()
    for seed in (1, 2, 1):
        env.reset(seed=seed)
        yaws.add(round(env._motion.yaw_deg, 6))
    assert len(yaws) == 2  # the same seed draws the same yaw, another seed another one
    r = evaluate(PolicySource("controller", "oracle"), yaw.conditions[0].env_config, episodes=2, seed=3,
                 progress=False, keep_episodes=True)
    assert r["success_rate"] == 1.0 and r["heading_error_deg"]["n"] == 2  # the paper's actions never turn


def test_a_flight_world_file_gives_the_pad_motion_values(tmp_path):
    """"random" is a suite's per-episode draw; a world file that a SITL and a companion share must say the values
    (one line, exit 2, before anything starts)."""
    world = tmp_path / "moving.toml"
    world.write_text('[pad_motion]\nkind = "line"\nspeed_mps = 0.3\nheading_deg = "random"\n')
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    r = subprocess.run([sys.executable, "-m", "mavland", "fly", "--policy", "ddqn_landing", "--world", str(world),
                        "--connect", f"udpin://127.0.0.1:{port}", "--connect-timeout", "2"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "pad_motion.heading_deg" in r.stderr, r.stderr[-1500:]


def test_a_turned_pad_flies_through_the_sitl_as_in_process(tmp_path):
    """The yaw suite's first still episode (the pad turned by a drawn angle) via SITL: the episode's world file
    carries the drawn yaw, the companion's sim camera renders the turned pad, and the card lands on it as it does
    in-process."""
    from sitl_instances import next_instance

    from mavland.benchmark import parse_controller, run_cells, run_sitl_episode

    suite = load_suite("yaw")
    spec = parse_controller("ddqn=policy:ddqn_landing")
    (i, k, seed), = suite.episode_plan(1)
    rec = run_sitl_episode(spec, suite, i, k, seed, tmp_path, speed=0.0, instance=next_instance(), timeout_s=120.0)
    import tomllib

    drawn = tomllib.loads((tmp_path / f"{suite.name}_{i}.toml").read_text())["pad_motion"]["yaw_deg"]
    assert drawn != 0.0 and -180.0 <= drawn < 180.0  # the episode's draw, written for both processes
    inproc = run_cells([spec], [suite], 1)[(0, 0)][0]
    assert inproc["outcome"] == "landed" and inproc["touchdown_error_m"] < 0.05
    assert rec["outcome"] == "landed" and rec["touchdown_error_m"] < 0.05, rec


def test_the_tracking_pbvs_follows_a_pad_the_still_one_loses():
    """aruco-pbvs-tracking (the target's velocity estimated and fed forward) lands on a pad driving straight at
    0.3 m/s, where aruco-pbvs loses it; aruco-pbvs itself is unchanged (its stored cells reproduce: test_one_home)."""
    base = LandingEnvConfig.randomized()
    cfg = base.replace(world=base.world.replace(pad_motion=PadMotion("line", 0.3, 60.0)))
    track = evaluate(PolicySource("controller", "aruco-pbvs-tracking"), cfg, episodes=2, seed=11, progress=False)
    still = evaluate(PolicySource("controller", "aruco-pbvs"), cfg, episodes=2, seed=11, progress=False)
    assert track["success_rate"] == 1.0 and track["touchdown_error_m"]["max"] < 0.1, track["outcomes"]
    assert still["success_rate"] == 0.0


def test_the_tracking_pbvs_follows_a_circling_pad_through_its_blind_last_metre():
    """Below ~0.6 m the detector loses the marker and the final approach flies on the filter's prediction: with the
    target's acceleration estimated (accel_tau_s) the prediction follows the circle; without it (a tangent) the
    vehicle leaves the cube zone."""
    import dataclasses as dc

    from mavland.baselines.aruco_pbvs import TRACKING_CONFIG, ArucoPBVSTrackingController

    base = LandingEnvConfig.randomized()
    env = LandingEnv(base.replace(world=base.world.replace(pad_motion=PadMotion("circle", 0.3, 40.0, radius_m=2.0))))
    outcomes = {}
    for tau in (TRACKING_CONFIG.accel_tau_s, 0.0):
        ctl = ArucoPBVSTrackingController(env, config=dc.replace(TRACKING_CONFIG, accel_tau_s=tau))
        got = []
        for seed in (3, 4):
            obs, _ = env.reset(seed=seed)
            ctl.reset(seed)
            while True:
                obs, _, te, tr, info = env.step_setpoint(ctl.act(obs))
                if te or tr:
                    break
            got.append((info["outcome"], info["touchdown_error_m"]))
        outcomes[tau] = got
    assert TRACKING_CONFIG.accel_tau_s > 0
    assert all(o == "landed" and e <= 0.2 for o, e in outcomes[TRACKING_CONFIG.accel_tau_s]), outcomes  # the success radius
    assert all(o == "left_cube" for o, _ in outcomes[0.0]), outcomes


def test_the_tracking_pbvs_turns_to_the_pads_heading():
    """aruco-pbvs-tracking reads the pad's heading from each detection's pose (within a degree of the world's) and
    turns to it: it lands aligned on a turned still pad, and close on a turning one, where aruco-pbvs keeps its start
    yaw."""
    from mavland.baselines.aruco_pbvs import ArucoPBVSTrackingController

    base = LandingEnvConfig.randomized()
    for yaw_deg in (37.0, -120.0):
        cfg = base.replace(world=base.world.replace(marker=dataclasses.replace(base.world.marker, yaw_deg=yaw_deg)))
        env = LandingEnv(cfg)
        ctl = ArucoPBVSTrackingController(env)
        obs, _ = env.reset(seed=5)
        ctl.reset(5)
        while ctl.core.marker_yaw_rad is None:
            obs, *_ = env.step_setpoint(ctl.act(obs))
        assert abs(math.degrees(ctl.core.marker_yaw_rad) - yaw_deg) < 1.0
        env.close()
    turning = base.replace(world=base.world.replace(pad_motion=PadMotion("still", 0.0, 0.0, yaw_rate_dps=5.0, yaw_deg=None)))
    turned = base.replace(world=base.world.replace(marker=dataclasses.replace(base.world.marker, yaw_deg=37.0)))
    # on the turning pad (5 deg/s) the landing below 0.2 m holds its yaw, as AUTO.LAND does, while the pad turns on
    # for its last ~2 s: about 10 deg more, plus the loop's lag
    for cfg, bound in ((turned, 2.0), (turning, 25.0)):
        track = evaluate(PolicySource("controller", "aruco-pbvs-tracking"), cfg, episodes=2, seed=13, progress=False,
                         keep_episodes=True)
        still = evaluate(PolicySource("controller", "aruco-pbvs"), cfg, episodes=2, seed=13, progress=False,
                         keep_episodes=True)
        assert track["success_rate"] == 1.0, track["outcomes"]
        errors = [e["heading_error_deg"] for e in track["episodes_detail"]]
        assert all(abs(e) < bound for e in errors), errors
        assert max(abs(e["heading_error_deg"]) for e in still["episodes_detail"]) > 30.0


@pytest.mark.parametrize("controller", ["aruco-pbvs-tracking", "precland-follow"])
def test_moving_turned_pad_followed_and_aligned_through_the_sitl(tmp_path, controller):
    """The yaw suite's first moving episode (the pad turned by a drawn angle, driving straight at 0.3 m/s) via SITL:
    the companion's tracking controller (its yaw rate through MAVSDK's VelocityBodyYawspeed), and the SITL's
    precision landing with PLD_FOLLOW / PLD_YAW_ALIGN set by the companion and the pad's heading streamed in
    LANDING_TARGET.q, each land on the pad where it is at touchdown, turned to its heading."""
    from sitl_instances import next_instance

    from mavland.benchmark import parse_controller, run_sitl_episode

    suite = load_suite("yaw")
    k = [c.name for c in suite.conditions].index("moving-0.3")
    (i, _, seed), = [p for p in suite.episode_plan(suite.episodes) if p[1] == k][:1]
    rec = run_sitl_episode(parse_controller(controller), suite, i, k, seed, tmp_path, speed=0.0,
                           instance=next_instance(), timeout_s=180.0)
    assert rec["outcome"] == "landed" and rec["touchdown_error_m"] < 0.10, rec
    assert abs(rec["heading_error_deg"]) < 3.0, rec


def test_precland_follow_is_refused_before_arming_by_an_autopilot_without_its_parameters():
    """HEALTH sets PLD_FOLLOW / PLD_YAW_ALIGN before arming (the SITL has them: the flight above); an autopilot that
    refuses a PARAM_SET of them (a stock PX4 has neither) ends the flight before arming with REFUSED (exit 3)."""
    import asyncio
    import types

    from mavkit.errors import ExitCode
    from mavland.companion.precland import set_follow_params
    from mavland.companion.states import FlightError

    class NoSuchParam:  # MAVSDK's ParamAsync answering as for a parameter the autopilot does not have
        async def set_param_int(self, name, value):
            raise RuntimeError(f"set_param_int {name}: WRONG_TYPE_OR_NAME")

    events = []
    f = types.SimpleNamespace(vehicle=types.SimpleNamespace(param=NoSuchParam()), event=lambda *a, **k: events.append(a))
    with pytest.raises(FlightError) as ei:
        asyncio.run(set_follow_params(f))
    assert ei.value.code == ExitCode.REFUSED and "PLD_FOLLOW" in str(ei.value) and "\n" not in str(ei.value)
    assert events == []
