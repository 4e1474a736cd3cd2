"""Project conventions: `sitl` stands alone, one exit-code table, errors are one stderr line."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

from mavkit.errors import ExitCode
from mavland import cli

ROOT = Path(__file__).resolve().parents[1]

# run `python -m sitl ARGS` as runpy does, then report every imported module of the `mavland` package
_RUN_SITL = (
    "import runpy, sys\n"
    "sys.argv = ['sitl', *sys.argv[1:]]\n"
    "try:\n"
    "    runpy.run_module('sitl', run_name='__main__', alter_sys=True)\n"
    "except SystemExit as exc:\n"
    "    code = exc.code\n"
    "else:\n"
    "    code = 0\n"
    "print('MAVLAND_MODULES', sorted(m for m in sys.modules if m == 'mavland' or m.startswith('mavland.')))\n"
    "sys.exit(code)\n"
)


def _run_sitl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _RUN_SITL, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_python_m_sitl_help_imports_no_mavland():
    r = _run_sitl("--help")
    assert r.returncode == 0, r.stderr
    assert "usage: python -m sitl" in r.stdout and "--instance" in r.stdout
    assert "MAVLAND_MODULES []" in r.stdout, r.stdout


def test_python_m_sitl_bad_config_is_one_stderr_line_without_mavland(tmp_path):
    r = _run_sitl("--world", str(tmp_path / "missing.toml"))
    assert r.returncode == ExitCode.USAGE
    assert r.stderr.startswith("python -m sitl: error: bad configuration: ")
    assert "missing.toml" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "MAVLAND_MODULES []" in r.stdout and "error" not in r.stdout, r.stdout


def _imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
    return names


def test_no_sitl_file_imports_mavland():
    offenders = []
    for path in sorted((ROOT / "sitl").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if any(n == "mavland" or n.startswith("mavland.") for n in _imports(path)) or re.search(
                r"import_module\(\s*[\"']mavland", text):
            offenders.append(str(path.relative_to(ROOT)))
    assert offenders == []


def test_exit_code_table():
    assert {c.name: int(c) for c in ExitCode} == {"OK": 0, "ERROR": 1, "USAGE": 2, "REFUSED": 3, "ABORTED": 4,
                                                   "LINK_LOST": 5, "TAKEOVER": 6, "HANGUP": 129, "INTERRUPTED": 130,
                                                   "TERMINATED": 143}
    from mavkit.errors import EXIT_CODE_MEANING

    doc = (ROOT / "docs" / "CLI.md").read_text(encoding="utf-8")
    table = doc[doc.index("## Exit codes"):]
    assert set(EXIT_CODE_MEANING) == set(ExitCode)
    for c in ExitCode:  # the doc's table says what the code's one home says
        assert f"| {int(c)} | `{c.name}` | {EXIT_CODE_MEANING[c]} |" in table, f"{c.name}: docs/CLI.md differs from EXIT_CODE_MEANING"


# `fly` returns the companion's codes (mavland.companion.app); converted there
def test_commands_return_exit_codes_not_numbers():
    bare = []
    for path in sorted((ROOT / "mavland" / "commands").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Return) and isinstance(node.value, ast.Constant) and type(node.value.value) is int:
                bare.append(f"{path.name}:{node.lineno}: return {node.value.value}")
    assert bare == [], "use mavkit.errors.ExitCode"


def _one_stderr_line(capsys, prefix: str) -> str:
    cap = capsys.readouterr()
    assert cap.out == "", cap.out
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), cap.err
    return lines[0]


def test_mavland_sitl_bad_config(capsys, tmp_path):
    assert cli.main(["sitl", "--world", str(tmp_path / "missing.toml")]) == ExitCode.USAGE
    assert "missing.toml" in _one_stderr_line(capsys, "mavland sitl: error: bad configuration: ")


def test_export_errors_go_to_stderr(capsys, tmp_path):
    import torch  # noqa: F401 - the train extra is part of the test install: no torch is a broken install
    missing = tmp_path / "none.pt"
    assert cli.main(["export", "--checkpoint", str(missing), "--output", str(tmp_path / "p.json")]) == ExitCode.USAGE
    assert str(missing) in _one_stderr_line(capsys, "mavland export: error: ")
    missing.write_bytes(b"")
    assert cli.main(["export", "--checkpoint", str(missing), "--output", str(tmp_path / "p.json"),
                     "--eval-episodes", "-1"]) == ExitCode.USAGE
    assert "--eval-episodes" in _one_stderr_line(capsys, "mavland export: error: ")


def test_train_errors_go_to_stderr(capsys, tmp_path):
    import torch  # noqa: F401 - the train extra is part of the test install: no torch is a broken install
    rc = cli.main(["train", "--run-dir", str(tmp_path / "run"), "--set", "no_such_key=1", "--no-progress"])
    assert rc == ExitCode.USAGE
    assert "no_such_key" in _one_stderr_line(capsys, "mavland train: error: ")
    assert not (tmp_path / "run").exists()


def test_benchmark_report_only_without_cells_is_usage(capsys, tmp_path):
    assert cli.main(["benchmark", "--report-only", "--out-dir", str(tmp_path)]) == ExitCode.USAGE
    _one_stderr_line(capsys, "mavland benchmark: ")


def test_benchmark_report_only_names_a_truncated_cell_in_one_line(capsys, tmp_path):
    """A cell cut short (a benchmark killed while an older version wrote it) is refused by name, not a traceback;
    cells are now written whole or not at all (mavland.atomic), and no temporary file is left beside them."""
    from mavkit.atomic import atomic_write_text

    (tmp_path / "cells").mkdir()
    atomic_write_text(tmp_path / "cells" / "ddqn__paper.json", '{"schema": 1, "controller": {"lab')
    assert [p.name for p in (tmp_path / "cells").iterdir()] == ["ddqn__paper.json"]
    plain = tmp_path / "plain.json"
    plain.write_text("{}")  # an atomic write gets the mode a plain write gets (not the temporary file's 0600)
    assert (tmp_path / "cells" / "ddqn__paper.json").stat().st_mode == plain.stat().st_mode
    assert cli.main(["benchmark", "--report-only", "--out-dir", str(tmp_path)]) == ExitCode.USAGE
    line = _one_stderr_line(capsys, "mavland benchmark: ")
    assert "ddqn__paper.json" in line and "not a benchmark cell" in line
