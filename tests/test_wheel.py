"""The product as a user installs it: a wheel built from this tree, installed into a fresh virtual environment
outside the checkout, run from another folder. It must carry its data (shipped cards by name, suites, recipes,
the demo world, the license) and need nothing of the checkout.

The fresh venv gets the wheel with `pip install --no-deps` (no index is reached); its dependencies come from
the test's own environment through a `.pth` line, which adds that site-packages to `sys.path` after the
venv's own without running its `.pth` files, so this checkout's editable install is not seen. The test
asserts that every module imported comes from the fresh venv, not from the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

import mavland

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]


def _tree_files() -> list[str]:
    """The files of this tree that git keeps or would keep (tracked + untracked, not ignored)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True, timeout=30)
    return [f for f in out.stdout.decode().split("\0") if f and (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, venv bin, a folder outside the checkout, the wheel's path)."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"  # a copy of the tree: the build's own build/ and egg-info stay out of the checkout
    for f in _tree_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    dist = base / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q", "-w", str(dist)],
                   check=True, timeout=180, capture_output=True)
    (wheel,) = dist.glob("mavland-*.whl")
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "zz_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)],
                   check=True, timeout=120, capture_output=True)
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    return py, venv / "bin", elsewhere, wheel


def _run(installed, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    _py, bindir, elsewhere, _ = installed
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["OMP_WAIT_POLICY"] = "PASSIVE"
    env["PATH"] = f"{bindir}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run([str(bindir / "mavland"), *args], cwd=elsewhere, capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_the_wheel_carries_the_data_and_the_license(installed):
    *_, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for card in ("ddqn_landing", "ddqn_robust", "dqn_baseline", "dqn_robust", "ddqn_camera_only"):
        assert f"mavland/data/policies/{card}.json" in names and f"mavland/data/policies/{card}.onnx" in names
    for f in ("mavland/data/suites/paper.toml", "mavland/data/recipes/ddqn_landing.toml",
              "mavland/data/configs/ddqn_landing.toml", "mavland/data/configs/distributions/robust_hard.toml",
              "mavland/data/configs/sweeps/pure_rl.toml", "mavland/companion/demo_world.toml",
              "mavsim/aircraft/mavland_f450.xml", "mavland/py.typed", "mavsim/py.typed", "sitl/py.typed"):
        assert f in names, f
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert not any(n.startswith(("tests/", "tools/", "docs/")) for n in names)


def test_installed_mavland_runs_from_another_folder_with_its_own_data(installed):
    py, _bindir, elsewhere, _ = installed
    where = subprocess.run([str(py), "-c", "import mavland, mavsim, sitl, mavland.resources as r; "
                            "print(mavland.__file__); print(mavsim.__file__); print(sitl.__file__); print(r.data_root())"],
                           cwd=elsewhere, capture_output=True, text=True, check=True,
                           env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"}).stdout.split()
    venv = str(py.parent.parent)
    assert all(w.startswith(venv) for w in where), where  # not the checkout's
    assert where[3].endswith(os.path.join("mavland", "data"))

    r = _run(installed, "--version")
    assert r.returncode == 0 and r.stdout.strip() == f"mavland {mavland.__version__}", (r.stdout, r.stderr)

    r = _run(installed, "card", "ddqn_landing", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["recipe"]["name"] == "ddqn_landing"

    r = _run(installed, "demo", "--instance", str(next_instance()), "--out-dir", "demo", timeout=180)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    result = json.loads((elsewhere / "demo" / "run.result.json").read_text())
    assert result["outcome"] == "landed" and result["touchdown_error_m"] < 0.2, result
    assert (elsewhere / "demo" / "run.rrd").stat().st_size > 0

    r = _run(installed, "eval", "--policy", "ddqn_landing", "--episodes", "5", "--output", "eval.json")
    assert r.returncode == 0, r.stderr[-2000:]
    ev = json.loads((elsewhere / "eval.json").read_text())
    assert ev["episodes"] == 5 and ev["success_rate"] >= 0.8, ev

    r = _run(installed, "benchmark", "--suites", "paper", "--episodes", "2", "--controllers", "aruco-pbvs",
             "ddqn=policy:ddqn_landing", "--out-dir", "bench")
    assert r.returncode == 0, r.stderr[-2000:]
    cells = sorted(p.name for p in (elsewhere / "bench" / "cells").glob("*.json"))
    assert len(cells) == 2, cells
