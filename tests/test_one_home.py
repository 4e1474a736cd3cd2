"""One home for each fact: the homes exist, the others import them, and no second copy creeps back.

Source files are read as text (comments and docstrings stripped via `ast` where a literal would
otherwise match prose). Each check names the home to use instead.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CODE = sorted(p for d in ("mavland", "mavkit", "sitl", "mavproto", "tools") for p in (ROOT / d).rglob("*.py"))


def _code_literals(path: Path) -> list[tuple[int, object]]:
    """(line, value) of every constant in the module's code, docstrings excluded."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                docs.add(id(first.value))
    return [(n.lineno, n.value) for n in ast.walk(tree) if isinstance(n, ast.Constant) and id(n) not in docs]


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def test_no_function_runs_over_100_lines():
    """The house rule (docs/ARCHITECTURE.md): a function a reader takes in at once; train() within 90."""
    long = []
    for path in sorted(p for d in ("mavland", "mavsim", "sitl", "mavkit", "mavproto") for p in (ROOT / d).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > 100 or (node.name == "train" and _rel(path) == "mavland/train.py" and n > 90):
                    long.append(f"{_rel(path)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long


def test_the_companion_imports_no_sitl_module():
    """The protocol (ports, PX4 modes, the MAVLink encoder, lockstep, the world fingerprint) is `mavproto`'s, owned
    by neither end: importing every companion module loads no module of the emulator's package."""
    mods = sorted(f"mavland.companion.{p.stem}" for p in (ROOT / "mavland" / "companion").glob("*.py") if p.stem != "__init__")
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "print(sorted(m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]", f"the companion loads {r.stdout.strip()}: take the fact from mavproto"


def test_tools_and_studies_use_the_public_api_only():
    """A tool or a study imports only public names of our packages (no `_private` one), and no script edits
    sys.path (they run from a set-up checkout: `python -m tools.NAME`)."""
    ours = ("mavland", "mavkit", "mavsim", "mavproto", "sitl")
    bad = []
    for path in sorted((ROOT / "tools").glob("*.py")) + sorted((ROOT / "studies").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in ours:
                bad += [f"{_rel(path)}:{node.lineno} {node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
            if isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name) \
                    and node.value.id == "sys":
                bad.append(f"{_rel(path)}:{node.lineno} sys.path")
    assert not bad, bad


LAYERS = {"mavkit": set(), "mavsim": {"mavkit"}, "mavproto": {"mavkit", "mavsim"},
          "sitl": {"mavkit", "mavsim", "mavproto"}}  # docs/ARCHITECTURE.md


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_the_lower_packages_import_only_what_lies_below_them(package):
    """mavkit imports none of ours, mavsim only mavkit, mavproto those two, sitl those three (no circle can form)."""
    ours = {"mavland", "mavkit", "mavsim", "mavproto", "sitl"}
    bad = []
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else []
            for name in names:
                top = name.split(".")[0]
                if top in ours and top != package and top not in LAYERS[package]:
                    bad.append(f"{_rel(path)}:{node.lineno} imports {name}")
    assert not bad, bad


@pytest.mark.parametrize("port", [14540, 14580, 18570, 19410, 19450])
def test_px4_port_numbers_live_in_mavproto_ports(port):
    """The PX4 port layout: `mavproto.ports` (help texts may quote it; code may not compute it)."""
    offenders = []
    for p in CODE:
        if _rel(p) == "mavproto/ports.py":
            continue
        for line, v in _code_literals(p):
            if type(v) is int and v == port:
                offenders.append(f"{_rel(p)}:{line}")
    assert not offenders, f"port {port} outside mavproto/ports.py (use mavproto.ports.px4_ports): {offenders}"


def test_task_constants_live_in_mavland_task():
    """Start / low / land altitudes and the episode cap: `mavland.task` (the companion reads a card's)."""
    from mavland import task

    homes = {"mavland/task.py"}
    watched = {task.START_ALTITUDE_M, task.LOW_ALTITUDE_M, task.MAX_STEPS}
    offenders = []
    for p in (ROOT / "mavland").rglob("*.py"):
        if _rel(p) in homes:
            continue
        for line, v in _code_literals(p):
            if type(v) in (int, float) and v in watched:
                offenders.append(f"{_rel(p)}:{line} ({v})")
    assert not offenders, f"task constants outside mavland/task.py: {offenders}"


def test_outcomes_and_reward_have_one_definition():
    from mavland import landing_env, metrics, task

    assert landing_env.OUTCOMES is task.OUTCOMES and landing_env.landing_reward is task.landing_reward
    assert set(task.OUTCOMES) == {"landed", "marker_lost", "left_cube", "timeout"}
    defs = [f"{_rel(p)}" for p in CODE if re.search(r"^OUTCOMES\b[^=\n]*=", p.read_text(encoding="utf-8"), re.M)]
    assert defs == ["mavland/task.py"], defs
    assert not hasattr(metrics, "OUTCOMES") or metrics.OUTCOMES is task.OUTCOMES
    # eq. (8) is computed by landing_reward only
    src = (ROOT / "mavland" / "landing_env.py").read_text(encoding="utf-8")
    assert "* c.alpha" not in src and "landing_reward(" in src


def test_controller_names_come_from_the_registry():
    from mavland.controller_registry import CONTROLLERS, companion_controllers

    assert set(companion_controllers()) == {"aruco-pbvs", "aruco-pbvs-quantised", "aruco-pbvs-tracking", "precland",
                                            "precland-follow"}
    from mavland.controller_registry import MavlinkOnlyControllerError

    for name, info in CONTROLLERS.items():
        if info.sitl_only:  # only through MAVLink: no in-process factory, and resolving says so
            assert info.factory is None, name
            with pytest.raises(MavlinkOnlyControllerError):
                info.resolve()
        else:
            assert callable(info.resolve()), name
    offenders = [f"{_rel(p)}:{line}" for p in (ROOT / "mavland").rglob("*.py") if _rel(p) != "mavland/controller_registry.py"
                 for line, v in _code_literals(p) if isinstance(v, tuple) and "aruco-pbvs" in v]
    offenders += [f"{_rel(p)}" for p in (ROOT / "mavland").rglob("*.py")
                  if re.search(r"^\s*(CONTROLLERS|CONTROLLER_NAMES|BASELINES)\s*[:=]", p.read_text(encoding="utf-8"), re.M)
                  and _rel(p) != "mavland/controller_registry.py"]
    assert not offenders, f"controller lists outside mavland/controller_registry.py: {offenders}"
    # `mavland fly --help` lists exactly the registry's companion controllers
    r = subprocess.run([sys.executable, "-m", "mavland", "fly", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "{aruco-pbvs,aruco-pbvs-tracking,aruco-pbvs-quantised,precland,precland-follow}" in r.stdout.replace("\n", "").replace(" ", ""), r.stdout


def test_rotation_and_fov_math_live_in_sitl_geometry():
    pat = re.compile(r"atan\(0\.5 \*|atan2\(2(\.0)? \* \(w \* z|s \* \(x \* y - w \* z\)|2 \* \(x \* y - w \* z\)")
    offenders = [_rel(p) for p in CODE if _rel(p) != "mavsim/geometry.py" and pat.search(p.read_text(encoding="utf-8"))]
    assert not offenders, f"rotation / FOV formulas outside mavsim/geometry.py: {offenders}"


def test_one_policy_card_loader_and_error():
    import mavland.companion.card_check as cc
    from mavland import policy_runtime

    assert cc.PolicyCardError is policy_runtime.PolicyCardError and issubclass(cc.PolicyCardError, ValueError)
    assert not hasattr(cc, "load_policy") and not hasattr(cc, "_OrtRuntime")
    offenders = [_rel(p) for p in CODE if _rel(p) != "mavland/policy_runtime.py"
                 and re.search(r"class \w*PolicyCardError|ort\.InferenceSession\(", p.read_text(encoding="utf-8"))]
    assert not offenders, offenders


def test_policy_runtime_honours_threads_and_requires_task_altitudes(tmp_path):
    from mavland.policy_runtime import PolicyCardError, load_policy

    card = ROOT / "policies" / "ddqn_landing.json"
    pol = load_policy(card, threads=2)
    assert pol.threads == 2 and pol.session.get_session_options().intra_op_num_threads == 2
    assert (pol.start_altitude_m, pol.land_altitude_m) == (2.8, 0.2)
    d = json.loads(card.read_text())
    del d["observation"]["task"]["land_altitude_m"]
    bad = tmp_path / card.name
    bad.write_text(json.dumps(d))
    (tmp_path / d["onnx"]["file"]).write_bytes((card.parent / d["onnx"]["file"]).read_bytes())
    with pytest.raises(PolicyCardError, match="land_altitude_m"):
        load_policy(bad)


def test_companion_threads_option_reaches_the_runtime():
    import asyncio

    from mavland.companion.app import Flight, FlyOptions

    async def prepared_threads() -> int:
        c = Flight(FlyOptions(policy=str(ROOT / "policies" / "ddqn_landing.json"), threads=2))
        await c.run_state_prepare()
        try:
            return c.decider.policy.threads
        finally:
            await c.close()

    assert asyncio.run(prepared_threads()) == 2


def test_stored_benchmark_cells_reproduce_in_process():
    """docs/results was made before the one-home refactoring: the first episodes of a policy cell and a
    classical-controller cell must come out bit for bit the same (the full check: tools/check_results_reproduce.py)."""
    r = subprocess.run([sys.executable, "-m", "tools.check_results_reproduce", "--cells", "ddqn__wind", "aruco-pbvs-quantised__image",
                        "--episodes", "3"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    out = json.loads(r.stdout)
    assert r.returncode == 0 and out["episodes"] == 6 and out["differ"] == 0, r.stdout[-3000:] + r.stderr[-2000:]


def test_test_sitl_instances_never_share_a_port():
    """tests/sitl_instances.py's pool: no two instances bind a common port, none clashes with the range the
    benchmark picks from, and instance 10 (its API link sends to the GCS port) is not in it."""
    from sitl_instances import BENCHMARK_RANGE, POOL

    from mavland.benchmark import free_sitl_instance
    from mavproto.ports import instances_clash

    assert len(set(POOL)) == len(POOL) >= 60
    assert not any(instances_clash(a, b) for i, a in enumerate(POOL) for b in POOL[i + 1:])
    assert not any(instances_clash(a, b) for a in POOL for b in BENCHMARK_RANGE if b != 10)  # it skips 10
    assert instances_clash(110, 150) and instances_clash(10, 3) and not instances_clash(3, 4)  # the rule can fail
    assert free_sitl_instance.__defaults__[:2] == (BENCHMARK_RANGE.start, BENCHMARK_RANGE.stop - 1)
