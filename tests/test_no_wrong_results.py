"""No silent wrong results: a SITL flying another world is refused; a benchmark never flies a foreign SITL."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import companion_url
from sitl.harness import SitlProcess

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "ddqn_landing.json"


def test_world_fingerprint_covers_the_camera_facts_only():
    import dataclasses

    from mavproto.fingerprint import world_fingerprint
    from mavsim.wind import WindConfig
    from mavsim.world import WorldConfig

    w = WorldConfig()
    fp = world_fingerprint(w)
    assert 0 <= fp < 2**30 and fp == world_fingerprint(WorldConfig())
    moved = dataclasses.replace(w, marker=dataclasses.replace(w.marker, centre_ne_m=(2.0, 0.0)))
    assert world_fingerprint(moved) != fp
    wider = dataclasses.replace(w, camera=dataclasses.replace(w.camera, hfov_deg=70.0))
    assert world_fingerprint(wider) != fp
    windy = dataclasses.replace(w, wind=WindConfig(speed_mps=3.0))  # the camera does not depend on the wind
    assert world_fingerprint(windy) == fp


def test_every_int_parameter_survives_the_float_transport():
    """An INT32 parameter travels bytewise in PARAM_VALUE's float: every value an int parameter may take must come
    back unchanged from the SITL's encoding (a pattern reading as a signalling NaN comes back quieted: the world
    fingerprint 0x7fb95fd4 once arrived as 0x7ff95fd4, and the companion refused a good flight as a world mismatch)."""
    from mavproto.fingerprint import FINGERPRINT_MAX, FINGERPRINT_PARAM, world_fingerprint
    from mavsim.world import WorldConfig
    from sitl.mavlink_params import MAV_PARAM_TYPE_INT32, decode_value, default_params, encode_value

    assert decode_value(encode_value(0x7FB95FD4, MAV_PARAM_TYPE_INT32), MAV_PARAM_TYPE_INT32) != 0x7FB95FD4  # the hazard
    defs = default_params(WorldConfig(), 0.0, 4, 1)
    ints = [d for d in defs if d.ptype == MAV_PARAM_TYPE_INT32]
    assert any(d.name == FINGERPRINT_PARAM and d.hi == FINGERPRINT_MAX for d in ints)
    for d in ints:
        for v in (d.lo, d.hi, d.default):
            assert decode_value(encode_value(v, d.ptype), d.ptype) == int(v), (d.name, v)
    assert 0 <= world_fingerprint(WorldConfig()) <= FINGERPRINT_MAX


def test_sitl_with_another_world_is_refused_before_arming(tmp_path):
    inst = next_instance()
    with SitlProcess("--gt-rate", "50", "--marker-ne", "2", "0", instance=inst, speed=3.0) as sitl:
        r = subprocess.run([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(inst), "--policy", str(POLICY),
                            "--no-images", "--result-json", str(tmp_path / "r.json")],
                           cwd=ROOT, capture_output=True, text=True, timeout=90)
        text = sitl.read_output()
        ready = sitl.ready
    res = json.loads((tmp_path / "r.json").read_text())
    assert r.returncode == 3 and res["outcome"] == "refused", r.stdout[-2000:] + r.stderr[-3000:]
    assert "world mismatch" in r.stderr and str(ready["world_fingerprint"]) in r.stderr, r.stderr[-3000:]
    assert res["touchdown_error_m"] is None and res["touched_down"] is False
    assert "armed" not in text.lower().replace("disarmed", ""), text[-2000:]


def test_two_benchmark_workers_never_claim_one_sitl_instance(tmp_path):
    """Free ports are not enough between parallel workers (one's SITL stops, another sees the instance free while the
    first starts its next): each worker holds a claim on its instance for the whole episode, and a held claim keeps
    another worker, and an explicit instance, off it."""
    from mavland.benchmark import SitlPortsBusy, parse_controller, run_sitl_episode
    from mavland.benchmark.via_sitl import claim_sitl_instance
    from mavland.suites import load_suite

    held = claim_sitl_instance(38)
    assert held is not None and claim_sitl_instance(38) is None  # another open file: refused, even in this process
    spec = parse_controller("aruco-pbvs-quantised")
    suite = load_suite("paper")
    (i, k, seed), *_ = suite.episode_plan(1)
    with pytest.raises(SitlPortsBusy, match="another benchmark worker holds it"):
        run_sitl_episode(spec, suite, i, k, seed, tmp_path, instance=38)
    held.close()
    again = claim_sitl_instance(38)
    assert again is not None
    again.close()


def test_benchmark_never_flies_a_foreign_sitl(tmp_path):
    from mavland.benchmark import SitlPortsBusy, free_sitl_instance, parse_controller, run_sitl_episode
    from mavland.suites import load_suite

    spec = parse_controller("aruco-pbvs-quantised")
    suite = load_suite("paper")
    (i, k, seed), *_ = suite.episode_plan(1)
    foreign = free_sitl_instance()  # the instance the benchmark would pick (7 on an idle machine)
    with SitlProcess("--gt-rate", "50", instance=foreign, speed=3.0):  # someone else's SITL there
        with pytest.raises(SitlPortsBusy, match=f"instance {foreign}"):
            run_sitl_episode(spec, suite, i, k, seed, tmp_path, instance=foreign)
        auto = free_sitl_instance()
        assert auto != foreign
        rec = run_sitl_episode(spec, suite, i, k, seed, tmp_path)  # picks free ports by itself
    assert rec["sitl_instance"] != foreign and rec["outcome"] == "landed" and rec["touchdown_error_m"] < 0.2, rec
