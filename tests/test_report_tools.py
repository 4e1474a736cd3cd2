"""The report tools (tools/sitl_parity.py, tools/condition_table.py) on small hand-made cells: each
figure is the one its docstring promises, and bad input is one error line with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"
STUDIES = TOOLS.parent / "studies"


def test_sitl_parity_compares_the_same_episodes_under_one_rule(tmp_path):
    def cell(via, recs):
        return {"via": via, "suite": {"name": "s"}, "controller": {"label": "p"}, "episodes_detail": recs}

    def r(i, outcome, err, **kw):
        return {"index": i, "seed": 100 + i, "outcome": outcome, "touchdown_error_m": err, **kw}

    inproc = cell("inprocess", [r(0, "landed", 0.05), r(1, "left_cube", None), r(2, "landed", 0.1), r(3, "landed", 0.1)])
    sitl = cell("sitl", [r(0, "landed", 0.05, env_cube_exit=None), r(1, "landed", 0.1, env_cube_exit={"t_s": 9.0}),
                         r(2, "landed", 0.12, env_cube_exit=None)])
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(inproc))
    b.write_text(json.dumps(sitl))
    tool = str(TOOLS / "sitl_parity.py")
    out = subprocess.run([sys.executable, tool, str(a), str(b)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["episodes"] == 3  # index 3 is in-process only
    assert doc["inprocess"]["successes"] == 2 and doc["sitl"]["successes"] == 3 and doc["sitl_env_rule"]["successes"] == 2
    assert doc["difference_points"] == 0.0 and doc["episodes_that_differ_under_one_rule"] == []
    b.write_text(json.dumps(dict(sitl, via="inprocess")))
    bad = subprocess.run([sys.executable, tool, str(a), str(b)], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("sitl_parity: error:") and bad.stderr.count("\n") == 1


def test_condition_table_has_one_row_per_condition_and_a_column_per_controller(tmp_path):
    cells = tmp_path / "cells"
    cells.mkdir()

    def cell(label, suite, per):
        doc = {"suite": {"name": suite}, "per_condition": {
            c: {"successes": k, "episodes": n, "success_ci95": [0.5, 0.9], "touchdown_error_m": {"median": m},
                "outcomes": {}} for c, (k, n, m) in per.items()}}
        (cells / f"{label}__{suite}.json").write_text(json.dumps(doc))

    cell("a", "s1", {"x": (9, 10, 0.042), "y": (10, 10, 0.01)})
    cell("b", "s1", {"x": (5, 10, None)})
    out = subprocess.run([sys.executable, str(TOOLS / "condition_table.py"), str(tmp_path), "--json", str(tmp_path / "t.json")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("| suite | condition | a: ") and "| b: " in lines[0]
    assert lines[2] == "| s1 | x | 9/10 (50-90), 4.2 cm | 5/10 (50-90), - |"
    assert lines[3] == "| s1 | y | 10/10 (50-90), 1.0 cm | - |"
    assert json.loads((tmp_path / "t.json").read_text())["s1/x"]["b"]["successes"] == 5
    bad = subprocess.run([sys.executable, str(TOOLS / "condition_table.py"), str(tmp_path / "none")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("condition_table: error:")


def _random_checkpoint(path, res: int, seed: int):
    import torch

    from mavland.agent import QNetwork

    torch.manual_seed(seed)
    kw = dict(obs_shape=(4, res, res), n_actions=9, obs_layout="KHW", dueling=True, size="small")
    net = QNetwork(**kw)
    torch.save({"net_kwargs": kw, "online": net.state_dict(),
                "config": {"env": {"resolution_px": res, "grayscale": True, "frame_stack": 4, "telemetry": []}}}, path)
    return path


def test_averaged_q_of_one_member_twice_flies_that_member_and_mixed_inputs_are_refused(tmp_path):
    """studies/averaged_q_eval.py: the mean of a network with itself is that network (the same episodes,
    the same touchdowns as `mavland eval`), and members that take different images are refused."""
    a = _random_checkpoint(tmp_path / "a.pt", 48, 0)
    tool = [sys.executable, str(STUDIES / "averaged_q_eval.py"), "--seed", "7", "--episodes", "2"]
    r = subprocess.run([*tool, "--out", str(tmp_path / "avg.json"), str(a), str(a)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    e = subprocess.run([sys.executable, "-m", "mavland", "eval", "--checkpoint", str(a), "--episodes", "2", "--seed", "7",
                        "--no-progress"], capture_output=True, text=True, timeout=300, cwd=TOOLS.parent)
    assert e.returncode == 0, e.stderr
    avg, single = json.loads((tmp_path / "avg.json").read_text()), json.loads(e.stdout)
    assert avg["members"] == [str(a), str(a)]
    assert avg["outcomes"] == single["outcomes"] and sum(avg["outcomes"].values()) == 2
    assert avg["touchdown_error_m"] == single["touchdown_error_m"] and avg["success_rate"] == single["success_rate"]
    b = _random_checkpoint(tmp_path / "b.pt", 64, 1)
    r = subprocess.run([*tool, "--out", str(tmp_path / "x.json"), str(a), str(b)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "different observations" in r.stderr


def test_paper_neighbourhood_flies_starts_inside_the_disc_and_the_fixed_start_as_eval_does(tmp_path):
    """studies/paper_neighbourhood.py: every start lies within the radius of the preset's start and they
    differ; the fixed-start figure is `mavland eval --preset paper`'s; bad arguments exit 2 in one line."""
    tool = [sys.executable, str(STUDIES / "paper_neighbourhood.py"), "--seed", "7", "--radius-m", "0.05"]
    out = tmp_path / "pn.json"
    r = subprocess.run([*tool, "--episodes", "3", "--out", str(out), "oracle"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    (c,) = doc["controllers"]
    offs = [e["start_offset_ne_m"] for e in c["episodes"]]
    assert len(offs) == 3 and len({tuple(o) for o in offs}) == 3
    assert all(0.0 < ((n - 0.5) ** 2 + (e - 0.3) ** 2) ** 0.5 <= 0.05 for n, e in offs), offs
    assert c["neighbourhood"]["episodes"] == 3 and doc["centre_ne_m"] == [0.5, 0.3]
    e = subprocess.run([sys.executable, "-m", "mavland", "eval", "--controller", "oracle", "--preset", "paper", "--episodes", "1",
                        "--seed", "7", "--no-progress"], capture_output=True, text=True, timeout=300, cwd=TOOLS.parent)
    assert e.returncode == 0, e.stderr
    assert c["fixed_start"]["touchdown_error_m"] == json.loads(e.stdout)["touchdown_error_m"]["median"]
    # choosing among candidates: the same starts, and the fixed start (a report figure) is not flown at all
    sel = tmp_path / "pn_sel.json"
    r = subprocess.run([*tool, "--episodes", "3", "--no-fixed-start", "--out", str(sel), "oracle"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc_sel = json.loads(sel.read_text())
    (cs,) = doc_sel["controllers"]
    assert cs["fixed_start"] is None and doc_sel["fixed_start_flown"] is False and doc["fixed_start_flown"] is True
    assert json.loads(r.stdout)["fixed_start_touchdown_m"] is None
    assert [e["start_offset_ne_m"] for e in cs["episodes"]] == offs
    assert cs["neighbourhood"]["touchdown_error_m"] == c["neighbourhood"]["touchdown_error_m"]
    # where the error arises: distances when first below each altitude, and the final offset N / E
    alt = tmp_path / "pn_alt.json"
    r = subprocess.run([*tool, "--episodes", "3", "--no-fixed-start", "--altitudes-m", "2", "0.53", "--out", str(alt), "oracle"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (ca,) = json.loads(alt.read_text())["controllers"]
    ba = ca["by_altitude"]
    assert ba["episodes_reaching_altitude"] == {"2": 3, "0.53": 3}
    far = ((0.5 ** 2 + 0.3 ** 2) ** 0.5) + 0.05  # no start is farther than this from the marker
    assert all(0.0 <= ba["median_distance_m_at_altitude_m"][h] < far for h in ("2", "0.53"))
    fn, fe = ba["final_offset_ne_mean_m"]
    assert (fn ** 2 + fe ** 2) ** 0.5 <= max(e["touchdown_error_m"] for e in ca["episodes"]) + 1e-9
    assert all("trajectory_ned_m" not in e for e in ca["episodes"])  # the trajectories are summarised, not stored
    bad = subprocess.run([*tool, "--episodes", "1", "--altitudes-m", "0", "--out", str(alt), "oracle"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("paper_neighbourhood: error:") and bad.stderr.count("\n") == 1
    bad = subprocess.run([*tool, "--episodes", "0", "--out", str(out), "oracle"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("paper_neighbourhood: error:") and bad.stderr.count("\n") == 1
    bad = subprocess.run([*tool, "--out", str(out), "no-such-controller"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unknown controller" in bad.stderr


def test_action_agreement_flies_the_policys_own_episodes_and_refuses_a_continuous_controller(tmp_path):
    """studies/action_agreement.py: a checkpoint flies the very episodes `mavland eval` flies (every decision
    counted once, in one altitude band), the filterless oracle can be the controller, and a controller that
    does not answer with the 9 action indices is one error line with exit 2."""
    a = _random_checkpoint(tmp_path / "a.pt", 48, 0)
    tool = [sys.executable, str(STUDIES / "action_agreement.py"), "--policy", str(a), "--seed", "7", "--episodes", "2"]
    out = tmp_path / "agree.json"
    r = subprocess.run([*tool, "--controller", "oracle", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    bands = doc["bands"]
    assert list(bands) == ["above 2 m", "1-2 m", "0.53-1 m", "below 0.53 m"]
    assert all(0 <= b["agree"] <= b["decisions"] for b in bands.values())
    e = subprocess.run([sys.executable, "-m", "mavland", "eval", "--checkpoint", str(a), "--preset", "randomized",
                        "--episodes", "2", "--seed", "7", "--no-progress"], capture_output=True, text=True, timeout=300,
                       cwd=TOOLS.parent)
    assert e.returncode == 0, e.stderr
    steps = json.loads(e.stdout)["episode_steps"]
    assert sum(b["decisions"] for b in bands.values()) == round(steps["mean"] * steps["n"])
    bad = subprocess.run([*tool, "--controller", "aruco-pbvs", "--out", str(tmp_path / "x.json")], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.startswith("action_agreement: error:") and bad.stderr.count("\n") == 1
