"""Architecture rules read from the source: the companion uses only public interfaces (MAVSDK's and
its own parts'), and the project's modules import each other without circles (lazy imports included)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mavland", "mavsim", "sitl")


def _private_reaches(path: Path, root: Path = ROOT) -> list[str]:
    """`x._name` where x is not `self` / `cls`: a private attribute of another object."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            out.append(f"{path.relative_to(root)}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_the_companion_touches_no_private_attribute_of_another_object():
    # MAVSDK's private `_plugin` / `System._system` included: the vehicle adapter (vehicle.py) uses
    # the public asyncio API only, and the states use Flight's public methods only
    found = [hit for p in sorted((ROOT / "mavland" / "companion").glob("*.py")) for hit in _private_reaches(p)]
    assert found == []


def test_the_private_reach_check_catches_one(tmp_path):
    p = tmp_path / "probe.py"
    p.write_text("def f(vehicle, self):\n    return vehicle.offboard._plugin, self._mine\n", encoding="utf-8")
    assert _private_reaches(p, tmp_path) == ["probe.py:2: vehicle.offboard._plugin"]


def _module_graph() -> dict[str, set[str]]:
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = p

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):  # every import, lazy ones too
            if isinstance(node, ast.Import):
                deps |= {r for a in node.names if (r := resolve(a.name))}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                for a in node.names:
                    r = f"{base}.{a.name}" if f"{base}.{a.name}" in mods else resolve(base)
                    if r:
                        deps.add(r)
        deps.discard(mod)
        graph[mod] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_no_import_circles_among_the_projects_modules():
    graph = _module_graph()
    assert "mavland.companion.app" in graph and "mavsim.world" in graph  # the graph is the real one
    assert "mavland.companion.states" in graph["mavland.companion.precland"]
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _hand_coded_mavlink_numbers(path: Path, root: Path = ROOT) -> list[str]:
    """`MAV_X = 6` / `MAVLINK_MSG_ID_X = 149`: a MAVLink enum or message id typed in, not taken from the dialect."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [e.id for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t]) if isinstance(e, ast.Name)]
            values = node.value.elts if isinstance(node.value, ast.Tuple) else [node.value]
            if any(n.startswith(("MAV_", "MAVLINK_MSG_ID_")) for n in names) and any(
                    isinstance(v, ast.Constant) and isinstance(v.value, int) for v in values):
                out.append(f"{path.relative_to(root)}:{node.lineno}")
    return out


def test_mavlink_numbers_come_from_pymavlinks_dialect(tmp_path):
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))] + sorted((ROOT / "tools").glob("*.py"))
    assert [hit for p in files for hit in _hand_coded_mavlink_numbers(p)] == []
    probe = tmp_path / "probe.py"
    probe.write_text("MAV_FRAME_LOCAL_NED = 1\nMAV_A, B = 3, 4\nMAV_OK = m.MAV_OK\n", encoding="utf-8")
    assert _hand_coded_mavlink_numbers(probe, tmp_path) == ["probe.py:1", "probe.py:2"]  # the check can fail


def _class(path: Path, name: str) -> ast.ClassDef:
    (cls,) = [c for c in ast.parse(path.read_text(encoding="utf-8")).body if isinstance(c, ast.ClassDef) and c.name == name]
    return cls


def _self_stores(cls: ast.ClassDef) -> dict[str, set[str]]:
    """Per method: the `self.x = ...` attributes it makes."""
    made: dict[str, set[str]] = {}
    for f in cls.body:
        if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for n in ast.walk(f):
                if (isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store) and isinstance(n.value, ast.Name)
                        and n.value.id == "self"):
                    made.setdefault(f.name, set()).add(n.attr)
    return made


COMPANION = ROOT / "mavland" / "companion"
TICK_MODULES = ("prepare.py", "control_loop.py", "precland.py", "landing.py")


def test_flight_creates_every_attribute_in_its_init():
    """Flight (and its engine, FlightMachine) make every attribute in __init__; no method adds one later."""
    machine = _self_stores(_class(COMPANION / "machine.py", "FlightMachine"))
    flight = _self_stores(_class(COMPANION / "flight.py", "Flight"))
    init = machine["__init__"] | flight["__init__"]
    for made in (machine, flight):
        later = set().union(*(v for k, v in made.items() if k != "__init__")) - init
        assert later == set()


def _flight_uses(path: Path) -> tuple[set[str], set[str]]:
    """In a tick module: the attributes read and written on the flight (`f.x`, `flight.x`)."""
    reads, writes = set(), set()
    for n in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in ("f", "flight"):
            (writes if isinstance(n.ctx, ast.Store) else reads).add(n.attr)
    return reads, writes


def test_every_state_uses_only_the_narrow_interface():
    """The states' ticks reach the flight only through `interface.FlightView`, and set only attributes
    the flight makes in its __init__ (PRECLAND included: no private method, no private attribute)."""
    view = _class(COMPANION / "interface.py", "FlightView")
    allowed = {n.target.id for n in view.body if isinstance(n, ast.AnnAssign)} | {
        n.name for n in view.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    init = _self_stores(_class(COMPANION / "machine.py", "FlightMachine"))["__init__"] | \
        _self_stores(_class(COMPANION / "flight.py", "Flight"))["__init__"]
    assert {"ctx", "command", "way_out", "schedule", "record_decision"} <= allowed  # the check reads the real protocol
    for mod in TICK_MODULES:
        reads, writes = _flight_uses(COMPANION / mod)
        assert reads, mod  # the check can see this module's uses
        assert reads - allowed == set(), mod
        assert writes - (allowed & init) == set(), mod
    flight = _class(COMPANION / "flight.py", "Flight")
    members = {n.name for n in ast.walk(flight) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    members |= _self_stores(flight)["__init__"] | _self_stores(_class(COMPANION / "machine.py", "FlightMachine"))["__init__"]
    members |= {n.name for n in _class(COMPANION / "machine.py", "FlightMachine").body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    assert allowed - members == set()  # the flight implements every member of the interface


def test_each_state_ticks_and_every_edge_is_guarded():
    """Every non-terminal state has a tick; every non-terminal target of an edge has an entry condition."""
    from mavland.companion.flight import Flight
    from mavland.companion.options import FlyOptions
    from mavland.companion.states import TERMINAL, TRANSITIONS, FlightState

    f = Flight(FlyOptions(policy="x.json"))
    for st in FlightState:
        if st not in TERMINAL:
            assert callable(getattr(f, f"run_state_{st.value}")), st
    targets = {t for tos in TRANSITIONS.values() for t in tos if t not in TERMINAL} | {FlightState.LANDED}
    for t in targets:
        assert f.entry_missing(t) is not None, t  # a fresh flight meets no entry condition: each one is checked




def _reaches(graph: dict[str, set[str]], mod: str) -> set[str]:
    seen, todo = set(), [mod]
    while todo:
        for d in graph.get(todo.pop(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_the_layout_shows_the_architecture():
    """`mavsim` (the world training and the SITL share) imports neither the emulator nor the product;
    the emulator (`sitl`) never imports `mavland`; training reaches no emulator module; the companion
    does not load the physics; no test harness ships in a package."""
    graph = _module_graph()
    assert {"mavsim.world", "mavsim.camera", "sitl.mavlink_server", "mavland.landing_env"} <= set(graph)
    assert [(m, d) for m, ds in graph.items() if m.startswith("mavsim") for d in ds if not d.startswith("mavsim")] == []
    assert [(m, d) for m, ds in graph.items() if m.startswith("sitl") for d in ds if d.startswith("mavland")] == []
    for mod in ("mavland.landing_env", "mavland.train", "mavland.evaluate"):
        assert {m for m in _reaches(graph, mod) if m.startswith("sitl")} == set(), mod
    companion = {m for m in graph if m.startswith("mavland.companion")}
    assert "mavsim.jsbsim_fdm" not in set().union(*(graph[m] for m in companion))
    assert not [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*testing*.py")]


def test_the_real_vehicle_companion_does_not_load_jsbsim():
    code = ("import sys\nimport mavland.companion.app, mavland.companion.ground_truth\n"
            "assert 'jsbsim' not in sys.modules, 'jsbsim imported'\nprint('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
