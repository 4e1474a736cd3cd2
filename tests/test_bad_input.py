"""Bad input: a clear one-line error and a documented exit code, never a traceback or a hang;
physically absurd world values are refused; the SITL stops instead of streaming a diverged world.

CLI cases run real processes (`sys.executable -m mavland ...` / `-m sitl`) with bounded timeouts;
the limits and the divergence guard are also checked in-process.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavkit.errors import ConfigError, ExitCode
from mavsim.camera import CameraConfig, GroundConfig, MarkerConfig
from mavsim.controller import ControllerConfig
from mavsim.errors import WorldDivergedError
from mavsim.flight_controller import LandConfig
from mavsim.geodesy import GeodeticOrigin
from mavsim.image_effects import ImageEffectsConfig
from mavsim.wind import WindConfig
from mavsim.world import WorldConfig
from sitl.config import BatteryConfig, SitlConfig

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]
NOT_UTF8 = b"\xff\xfe[marker]\n"
# the SITL's own links only (no GCS / ground-truth remotes); instances 35..37 are this file's
SITL_QUIET = ("--speed", "0", "--gcs-port", "0", "--gt-port", "0")


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def _one_error_line(r: subprocess.CompletedProcess, prog: str, code: ExitCode, *needles: str) -> str:
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "not_utf8.toml").write_bytes(NOT_UTF8)
    (d / "syntax.toml").write_text("[wind\nspeed_mps = 1\n", encoding="utf-8")
    (d / "a_directory.toml").mkdir()
    (d / "wind_1e6.toml").write_text("[wind]\nspeed_mps = 1e6\n", encoding="utf-8")
    (d / "random.pt").write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return d


# ------------------------------------------------------------------ mavland world-demo
@pytest.mark.parametrize("args, needle", [
    (["--frames", "0"], "--frames = 0"),
    (["--texture", "lava"], "texture"),
    (["--start", "0", "0", "-5"], "--start altitude = -5"),
    (["--start", "0", "0", "nan"], "--start"),
    (["--start", "100", "0", "3"], "--start north/east"),
    (["--seed", "-1"], "--seed"),
])
def test_world_demo_bad_arguments(tmp_path, args, needle):
    r = _run("mavland", "world-demo", "--out-dir", str(tmp_path / "wd"), *args)
    _one_error_line(r, "mavland world-demo", ExitCode.USAGE, needle)
    assert not (tmp_path / "wd").exists()


# ------------------------------------------------------------------ mavland export
@pytest.fixture(scope="module")
def truncated_checkpoint(tmp_path_factory):
    import torch  # the train extra is part of the test install: no torch is a broken install

    from mavland.agent import QNetwork
    from mavland.train_config import TrainConfig

    d = tmp_path_factory.mktemp("ck")
    net = QNetwork((4, 64, 64), 9, obs_layout="CHW", dueling=True)
    cfg = TrainConfig(env={"grayscale": True, "resolution_px": 64})
    full = d / "full.pt"
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": cfg.to_dict(), "seed": 1}, full)
    cut = d / "truncated.pt"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    return cut


def test_export_random_bytes_checkpoint(tmp_path, bad_files):
    import torch  # noqa: F401 - the train extra is part of the test install: no torch is a broken install
    ck = bad_files / "random.pt"
    r = _run("mavland", "export", "--checkpoint", str(ck), "--output", str(tmp_path / "p.json"), "--eval-episodes", "0")
    _one_error_line(r, "mavland export", ExitCode.USAGE, str(ck), "not a readable mavland checkpoint")
    assert not (tmp_path / "p.onnx").exists()


def test_export_truncated_checkpoint(tmp_path, truncated_checkpoint):
    r = _run("mavland", "export", "--checkpoint", str(truncated_checkpoint), "--output", str(tmp_path / "p.json"),
             "--eval-episodes", "0")
    _one_error_line(r, "mavland export", ExitCode.USAGE, str(truncated_checkpoint), "corrupt or truncated")


def test_read_checkpoint_refuses_weights_that_do_not_fit(tmp_path):
    import torch  # the train extra is part of the test install: no torch is a broken install

    from mavland.agent import QNetwork, read_checkpoint

    net = QNetwork((4, 64, 64), 9, obs_layout="CHW")
    other = QNetwork((4, 48, 48), 9, obs_layout="CHW")
    path = tmp_path / "mismatch.pt"
    torch.save({"online": other.state_dict(), "net_kwargs": net.kwargs}, path)
    with pytest.raises(ValueError, match="do not fit") as e:
        read_checkpoint(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


# ------------------------------------------------------------------ config files (SITL + loaders)
@pytest.mark.parametrize("name, needle", [
    ("not_utf8.toml", "not UTF-8"),
    ("syntax.toml", "invalid TOML"),
    ("a_directory.toml", "is a directory"),
    ("missing.toml", "does not exist"),
])
def test_sitl_config_file_errors(bad_files, name, needle):
    path = str(bad_files / name)
    r = _run("sitl", "--world", path, "--duration", "1", *SITL_QUIET, "--instance", str(next_instance()))
    _one_error_line(r, "python -m sitl", ExitCode.USAGE, path, needle)


@pytest.mark.parametrize("name", ["not_utf8.toml", "syntax.toml", "a_directory.toml", "missing.toml"])
def test_config_loaders_raise_one_line_config_error(bad_files, name):
    from mavsim.config import load_world_config
    from sitl.config import load_sitl_config

    for load in (load_world_config, load_sitl_config):
        with pytest.raises(ConfigError) as e:
            load(bad_files / name)
        assert str(bad_files / name) in str(e.value) and "\n" not in str(e.value)


def test_sitl_table_that_is_not_a_table():
    from sitl.config import sitl_config_from_dict

    with pytest.raises(ConfigError, match="sitl: expected a table, got int"):
        sitl_config_from_dict({"sitl": 5})


def test_sitl_refuses_absurd_wind(bad_files):
    r = _run("sitl", "--world", str(bad_files / "wind_1e6.toml"), "--duration", "1", *SITL_QUIET, "--instance", str(next_instance()))
    _one_error_line(r, "python -m sitl", ExitCode.USAGE, "wind.speed_mps", "1000000.0", "[0, 15]")
    assert "SITL ready" not in r.stdout


def test_train_config_file_errors(tmp_path, bad_files):
    import torch  # noqa: F401 - the train extra is part of the test install: no torch is a broken install
    for name, needle in (("not_utf8.toml", "not UTF-8"), ("a_directory.toml", "is a directory")):
        r = _run("mavland", "train", "--config", str(bad_files / name), "--run-dir", str(tmp_path / "run"), "--no-progress")
        _one_error_line(r, "mavland train", ExitCode.USAGE, str(bad_files / name), needle)
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------ other commands' counts and values
@pytest.mark.parametrize("args, prog, needle", [
    (["eval", "--controller", "oracle", "--episodes", "1000000000000", "--no-progress"], "mavland eval", "--episodes"),
    (["eval", "--controller", "oracle", "--episodes", "1", "--workers", "100000", "--no-progress"], "mavland eval", "--workers"),
    (["benchmark", "--via", "sitl", "--speed", "-1", "--suites", "paper", "--episodes", "1", "--no-progress"],
     "mavland benchmark", "--speed"),
    (["benchmark", "--suites", "paper", "--episodes", "100000000", "--no-progress"], "mavland benchmark", "--episodes"),
    (["train", "--set", "lr=-1", "--no-progress"], "mavland train", "'lr'"),
    (["train", "--set", "buffer_size=0", "--no-progress"], "mavland train", "'buffer_size'"),
    (["train", "--set", "torch_threads=100000", "--no-progress"], "mavland train", "'torch_threads'"),
    (["train", "--set", "env.wind_speed_range_mps=[0, 100]", "--no-progress"], "mavland train", "wind_speed_range_mps"),
])
def test_command_counts_and_values(tmp_path, args, prog, needle):
    if args[0] == "train":
        import torch  # noqa: F401 - the train extra is part of the test install: no torch is a broken install
        args = [*args, "--run-dir", str(tmp_path / "run")]
    if args[0] == "benchmark":
        args = [*args, "--out-dir", str(tmp_path / "bench")]
    r = _run("mavland", *args)
    _one_error_line(r, prog, ExitCode.USAGE, needle)


def test_replay_buffer_larger_than_memory_is_refused():
    from mavland.replay_buffer import ReplayBuffer, physical_memory_bytes

    assert physical_memory_bytes() is not None  # Linux reports it (/proc/meminfo): the refusal below depends on it
    with pytest.raises(ValueError, match="GiB"):
        ReplayBuffer(10**12, (4, 64, 64), frame_stack=4)


# ------------------------------------------------------------------ physical limits
# (build, key, the bad value as printed, the allowed range as printed)
LIMIT_CASES = [
    (lambda: WindConfig(speed_mps=1e6), "wind.speed_mps", "1000000.0", "[0, 15]"),
    (lambda: WindConfig(speed_mps=15.5), "wind.speed_mps", "15.5", "[0, 15]"),
    (lambda: WindConfig(gust_std_mps=8.0), "wind.gust_std_mps", "8.0", "[0, 5]"),
    (lambda: WindConfig(gust_vertical_std_mps=3.0), "wind.gust_vertical_std_mps", "3.0", "[0, 2.5]"),
    (lambda: WindConfig(gust_tau_s=0.01), "wind.gust_tau_s", "0.01", "[0.1, 60]"),
    (lambda: WindConfig(gust_tau_s=1e5), "wind.gust_tau_s", "100000.0", "[0.1, 60]"),
    (lambda: WorldConfig(physics_rate_hz=100_000), "world.physics_rate_hz", "100000", "200..2000"),
    (lambda: WorldConfig(rotor_drag_n_per_mps=50.0), "world.rotor_drag_n_per_mps", "50.0", "[0, 3]"),
    (lambda: WorldConfig(home=GeodeticOrigin(90.0, 0.0, 0.0)), "world.home.lat_deg", "90.0", "[-85, 85]"),
    (lambda: WorldConfig(home=GeodeticOrigin(0.0, 181.0, 0.0)), "world.home.lon_deg", "181.0", "[-180, 180]"),
    (lambda: WorldConfig(home=GeodeticOrigin(0.0, 0.0, 20000.0)), "world.home.alt_m", "20000.0", "[-500, 5000]"),
    (lambda: WorldConfig(marker=MarkerConfig(size_m=20.0, pad_size_m=28.0)), "marker.pad_size_m", "28.0", "ground.size_m"),
    (lambda: WorldConfig(marker=MarkerConfig(centre_ne_m=(7.9, 0.0))), "marker.pad_size_m", "7.9", "ground.size_m"),
    (lambda: ControllerConfig(rate_hz=1), "controller.rate_hz", "1", "10..500"),
    (lambda: ControllerConfig(vel_p_xy=1e4), "controller.vel_p_xy", "10000.0", "(0, 5]"),
    (lambda: ControllerConfig(att_p_rp=100.0), "controller.att_p_rp", "100.0", "(0, 12]"),
    (lambda: ControllerConfig(max_speed_xy_mps=100.0), "controller.max_speed_xy_mps", "100.0", "(0, 20]"),
    (lambda: ControllerConfig(max_accel_xy_mps2=50.0), "controller.max_accel_xy_mps2", "50.0", "(0, 15]"),
    (lambda: ControllerConfig(max_tilt_deg=80.0), "controller.max_tilt_deg", "80.0", "(0, 60)"),
    (lambda: ControllerConfig(hover_throttle=0.95), "controller.hover_throttle", "0.95", "[0.1, 0.8]"),
    (lambda: LandConfig(land_speed_mps=30.0), "land.land_speed_mps", "30.0", "(0, 3]"),
    (lambda: CameraConfig(width_px=100_000), "camera.width_px", "100000", "1..8192"),
    (lambda: CameraConfig(fx=100.0, fy=100.0, cx=500.0, cy=41.5), "camera.cx", "500.0", "[-0.5, 83.5]"),
    (lambda: CameraConfig(mount_offset_body_m=(0.0, 0.0, 5.0)), "camera.mount_offset_body_m", "5.0", "[-1, 1]"),
    (lambda: CameraConfig(mount_rpy_deg=(0.0, 170.0, 0.0)), "camera.mount_rpy_deg", "170.0", "[-90, 90]"),
    (lambda: GroundConfig(size_m=5000.0, px_per_m=1.0), "ground.size_m", "5000.0", "(0, 1000]"),
    (lambda: BatteryConfig(capacity_mah=1e9), "sitl.battery.capacity_mah", "1000000000.0", "[100, 30000]"),
    (lambda: BatteryConfig(cell_full_v=12.0), "sitl.battery.cell_full_v", "12.0", "[3.4, 4.45]"),
    (lambda: BatteryConfig(hover_current_a=1e4), "sitl.battery.hover_current_a", "10000.0", "[0.1, 100]"),
    (lambda: BatteryConfig(idle_current_a=20.0), "sitl.battery.idle_current_a", "20.0", "hover_current_a"),
    (lambda: SitlConfig(start_ned_m=(0.0, 0.0, 5.0)), "sitl.start_ned_m", "5.0", "[-50, 0]"),
    (lambda: SitlConfig(start_ned_m=(5000.0, 0.0, -3.0)), "sitl.start_ned_m", "5000.0", "[-1000, 1000]"),
    (lambda: SitlConfig(gt_rate_hz=0.01), "sitl.gt_rate_hz", "0.01", "[1, 50]"),
    (lambda: ImageEffectsConfig(latency_frames=10**9), "image_effects.latency_frames", "1000000000", "0..100"),
    (lambda: ImageEffectsConfig(noise_sigma=1e4), "image_effects.noise_sigma", "10000.0", "[0, 255]"),
    (lambda: ImageEffectsConfig(defocus_radius_px=5000.0), "image_effects.defocus_radius_px", "5000.0", "[0, 1000]"),
    (lambda: ImageEffectsConfig(contrast_gain_range=(0.5, 100.0)), "image_effects.contrast_gain_range", "100.0", "[0, 10]"),
]


@pytest.mark.parametrize("make, key, value, allowed", LIMIT_CASES, ids=[f"{c[1]}={c[2]}" for c in LIMIT_CASES])
def test_absurd_values_are_refused_naming_key_value_and_range(make, key, value, allowed):
    with pytest.raises(ConfigError) as e:
        make()
    msg = str(e.value)
    assert key in msg and value in msg and allowed in msg, msg
    assert "\n" not in msg


def test_limits_accept_their_edges_and_the_defaults():
    WindConfig(speed_mps=15.0, gust_std_mps=5.0, gust_vertical_std_mps=2.5, gust_tau_s=60.0)
    WindConfig(gust_tau_s=0.1)
    WorldConfig(physics_rate_hz=2000, rotor_drag_n_per_mps=3.0, home=GeodeticOrigin(-85.0, 180.0, 5000.0))
    WorldConfig(marker=MarkerConfig(centre_ne_m=(7.0, -7.0)))  # pad 0.7 m: reaches 7.49 m of the 8 m half-ground
    ControllerConfig(rate_hz=500, vel_p_xy=5.0, att_p_rp=12.0, hover_throttle=0.8, max_speed_xy_mps=20.0)
    CameraConfig(width_px=8192, height_px=8192)
    CameraConfig(fx=100.0, fy=100.0, cx=-0.5, cy=83.5, mount_rpy_deg=(90.0, -90.0, 180.0))
    GroundConfig(size_m=1000.0, px_per_m=8.0)
    BatteryConfig(capacity_mah=30_000.0, cell_full_v=4.45, cell_empty_v=2.5, hover_current_a=100.0, idle_current_a=100.0)
    SitlConfig(start_ned_m=(1000.0, -1000.0, -50.0), gt_rate_hz=1.0)
    SitlConfig(start_ned_m=(0.5, 0.3, 0.0))  # on the ground


def test_landing_env_limits_agree_with_the_world():
    from mavland.landing_env import LandingEnvConfig

    with pytest.raises(ConfigError, match=r"wind_speed_range_mps.*<= 15"):
        LandingEnvConfig.randomized(wind_speed_range_mps=(0.0, 20.0))
    with pytest.raises(ConfigError, match=r"wind_gust_std_mps.*<= 5"):
        LandingEnvConfig.randomized(wind_gust_std_mps=6.0)
    with pytest.raises(ConfigError, match=r"resolution_px.*8\.\.8192"):
        LandingEnvConfig.paper(resolution_px=10_000)
    LandingEnvConfig.randomized(wind_speed_range_mps=(0.0, 15.0), wind_gust_std_mps=5.0)


def test_mavlink_params_stay_inside_the_config_limits():
    """A PARAM_SET the emulator accepts must never make the world's config refuse it (ConfigError in a handler)."""
    from mavsim.controller import CONTROLLER_MAXIMA
    from mavsim.flight_controller import LAND_MAXIMA
    from sitl.mavlink_params import default_params

    defs = {d.name: d for d in default_params(WorldConfig(), 1.0, 4, 1)}
    for param, hi in (("MPC_XY_VEL_MAX", CONTROLLER_MAXIMA["max_speed_xy_mps"]),
                      ("MPC_Z_VEL_MAX_UP", CONTROLLER_MAXIMA["max_speed_up_mps"]),
                      ("MPC_Z_VEL_MAX_DN", CONTROLLER_MAXIMA["max_speed_down_mps"]),
                      ("MPC_LAND_SPEED", LAND_MAXIMA["land_speed_mps"]),
                      ("MPC_TKO_SPEED", LAND_MAXIMA["takeoff_speed_mps"])):
        assert 0 < defs[param].lo and defs[param].hi <= hi, param


# ------------------------------------------------------------------ divergence guard
def test_check_kinematics():
    from mavsim.world import check_kinematics

    check_kinematics((1.0, 2.0, -3.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0), 1.0)
    for k, why in (
        ((math.nan, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "non-finite"),
        ((0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, math.inf, 0.0), "non-finite"),
        ((2e17, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "10000 m from home"),
        ((0.0, 0.0, -3.0, 0.0, 150.0, 0.0, 0.0, 0.0, 0.0), "100 m/s"),
        ((0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "below the ground"),
    ):
        with pytest.raises(WorldDivergedError, match=why) as e:
            check_kinematics(k, 12.5)
        assert "sim time 12.50 s" in str(e.value) and "position NED" in str(e.value)


def _server(instance: int):
    from sitl.mavlink_server import SitlServer

    return SitlServer(SitlConfig(instance=instance, gcs_port=0, gt_port=0, speed=0))


def _diverge_after(fdm, n_good: int):
    """Make `fdm.kinematics` report a blown-up state after `n_good` more calls (a forced divergence)."""
    real, calls = fdm.kinematics, [0]

    def kinematics():
        calls[0] += 1
        k = real()
        return k if calls[0] <= n_good else (k[0], k[1], k[2], math.nan, *k[4:])
    fdm.kinematics = kinematics


def test_server_step_raises_and_sends_nothing_of_the_diverged_state():
    srv = _server(next_instance())
    try:
        for _ in range(5):
            srv.step()
        snap_t, snap_pos = srv.tel.snap.t_s, np.array(srv.tel.snap.pos, float)
        sent, t = srv.links["api"].sent, srv.t_s
        _diverge_after(srv.world.fdm, 0)
        with pytest.raises(WorldDivergedError, match="non-finite state"):
            srv.step()
        assert srv.links["api"].sent == sent and srv.t_s == t  # no telemetry, no clock tick
        assert srv.tel.snap.t_s == snap_t and np.array_equal(np.array(srv.tel.snap.pos, float), snap_pos)
        assert np.all(np.isfinite(snap_pos))
    finally:
        srv.close()


def test_server_run_stops_on_divergence():
    srv = _server(next_instance())
    try:
        _diverge_after(srv.world.fdm, 60)
        summary = srv.run()
        assert srv.diverged and "world diverged" in srv.diverged
        assert summary["server"]["steps"] < 100  # stopped at once, not after duration / forever
    finally:
        srv.close()


def test_run_sitl_exits_error_closes_links_and_prints_summary(monkeypatch, capsys):
    from mavproto.ports import px4_ports
    from mavsim.jsbsim_fdm import JSBSimQuad
    from sitl.mavlink_server import run_sitl

    real = JSBSimQuad.kinematics

    def kinematics(self):
        k = real(self)
        return k if self.time_s < 3.0 else (k[0], k[1], 5.0, *k[3:])  # 5 m under the ground
    monkeypatch.setattr(JSBSimQuad, "kinematics", kinematics)
    rc = run_sitl(SitlConfig(instance=next_instance(), gcs_port=0, gt_port=0, speed=0, duration_s=30.0))
    cap = capsys.readouterr()
    assert rc == ExitCode.ERROR
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m sitl: error: world diverged") and "below the ground" in err[0]
    line = next(ln for ln in cap.out.splitlines() if ln.startswith("SITL_SUMMARY "))
    summary = json.loads(line[len("SITL_SUMMARY "):])
    assert "world diverged" in summary["error"] and summary["sim_time_s"] < 5.0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # the links were closed: the port is free again
        s.bind(("127.0.0.1", px4_ports(37).api_local))


def test_sitl_process_blown_away_exits_error(tmp_path):
    """Accepted but hopeless: 15 m/s of wind against a controller allowed 0.01 m/s^2 of horizontal
    acceleration; the vehicle drifts ~15 m/s and the guard stops the SITL at 10 km (~670 sim s)."""
    cfg = tmp_path / "blown.toml"
    cfg.write_text("[wind]\nspeed_mps = 15\n[controller]\nmax_accel_xy_mps2 = 0.01\n"
                   "[sitl]\nstart_ned_m = [0.0, 0.0, -3.0]\n", encoding="utf-8")
    r = _run("sitl", "--world", str(cfg), *SITL_QUIET, "--instance", str(next_instance()), "--status-interval", "60", timeout=240)
    line = _one_error_line(r, "python -m sitl", ExitCode.ERROR, "world diverged", "10000 m from home")
    assert "position NED" in line
    summary = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("SITL_SUMMARY "))[len("SITL_SUMMARY "):])
    assert summary["error"] in line and 600 < summary["sim_time_s"] < 800
    assert sum("world diverged" in ln for ln in r.stdout.splitlines() if " ERROR " in ln) == 1  # logged once


def test_world_crosses_the_antimeridian_without_a_jump():
    from mavsim.flight_controller import Frame, VelocitySetpoint
    from mavsim.geodesy import geodetic_to_ned, ned_to_geodetic
    from mavsim.world import World

    home = GeodeticOrigin(0.0, 179.99999, 100.0)
    w = World(WorldConfig(home=home))
    w.reset(pos_ned_m=np.array([0.0, 0.0, -3.0]), airborne=True, settle_s=0.5)
    for _ in range(40):  # 4 s east at 3 m/s: crosses 180 deg after ~1.1 m
        s = w.step_control(VelocitySetpoint(0.0, 3.0, 0.0, Frame.NED))
    assert 5.0 < s.pos_ned_m[1] < 15.0
    lat, lon, alt = ned_to_geodetic(s.pos_ned_m, home.lat_deg, home.lon_deg, home.alt_m)
    assert -180.0 <= lon < -179.9999
    assert np.allclose(geodetic_to_ned(lat, lon, alt, home), s.pos_ned_m, atol=1e-3)
