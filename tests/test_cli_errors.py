"""One exit-code table for every command: the same bad input gives the same code and one `<prog>: error:` line
in every command, before any work (no folder created, no recording left), and the table of these cases in
docs/CLI.md is the one this test measures (`MAVLAND_WRITE_DOCS=1 pytest tests/test_cli_errors.py` rewrites it).

Every case runs the real command (`python -m mavland ...` / `python -m sitl`) from a scratch folder holding the
bad files, with a bounded timeout. None reaches a vehicle: the one that waits for an autopilot waits 2 s.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavkit.errors import ExitCode
from mavproto.ports import bound_ports

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "CLI.md"
BEGIN, END = "<!-- bad-input table: tests/test_cli_errors.py -->", "<!-- end of the bad-input table -->"
NOWHERE = "/nonexistent-mavland-folder"  # must not exist before or after (the commands create nothing there)
U, R, L = ExitCode.USAGE, ExitCode.REFUSED, ExitCode.LINK_LOST

# (command line after `mavland`, exit code, text the one error line must hold)
CASES: list[tuple[str, ExitCode, str]] = [
    ("eval --policy missing.json", U, "missing.json: policy card not found"),
    ("fly --policy missing.json", U, "missing.json: policy card not found"),
    ("demo --policy missing.json", U, "missing.json: policy card not found"),
    ("benchmark --controllers ddqn=policy:missing.json", U, "no such file missing.json"),
    ("card missing.json", U, "missing.json: policy card not found"),
    ("eval --policy corrupt.json", U, "corrupt.json: not a valid JSON policy card"),
    ("fly --policy corrupt.json", U, "corrupt.json: not a valid JSON policy card"),
    ("benchmark --controllers policy:corrupt.json --suites paper", U, "corrupt.json: not a valid JSON policy card"),
    ("card corrupt.json", U, "corrupt.json: not a valid JSON policy card"),
    ("sitl --world missing.toml", U, "missing.toml does not exist"),
    ("fly --policy ddqn_landing --world missing.toml", U, "missing.toml does not exist"),
    ("demo --world missing.toml", U, "missing.toml does not exist"),
    ("sitl --world bad.toml", U, "bad.toml: invalid TOML"),
    ("fly --policy ddqn_landing --world bad.toml", U, "bad.toml: invalid TOML"),
    ("demo --world wind.toml", U, "wind.speed_mps = 1000000.0"),
    ("train --config missing.toml --run-dir run", U, "missing.toml does not exist"),
    ("train --recipe missing.toml --run-dir run", U, "missing.toml does not exist"),
    ("train --recipe badrecipe.toml --run-dir run", U, "key 'bogus': unknown"),
    ("train --config ddqn_landing --set bogus=1 --run-dir run", U, "config key 'bogus': unknown"),
    ("train --resume --run-dir no_such_run", U, "no such run to resume"),
    ("eval --policy ddqn_landing --preset nope", U, "invalid choice: 'nope'"),
    ("eval --policy ddqn_landing --episodes 0", U, "--episodes = 0"),
    ("eval --policy ddqn_landing --calibration missing.yaml", U, "calibration file missing.yaml does not exist"),
    ("benchmark --suites nope", U, "unknown suite 'nope'"),
    ("benchmark --suites paper --flight-logs on", U, "--flight-logs on: the .tlog and .ulg come from SITL flights"),
    ("sweep missing.toml", U, "no such file: missing.toml"),
    ("sweep sweeps/pure_rl --workers 0", U, "--workers = 0"),
    ("replay missing.rrd", U, "missing.rrd does not exist"),
    ("replay a_folder", U, "a_folder is a folder, not a recording"),
    ("replay empty.rrd", U, "empty.rrd is empty, not a rerun recording"),
    (f"replay --plot {NOWHERE}/flight.png empty.rrd", U, f"folder {NOWHERE} does not exist"),
    ("export --checkpoint missing.pt --output card.json", U, "missing.pt not found"),
    (f"fly --policy ddqn_landing --save {NOWHERE}/run.rrd", U, f"--save {NOWHERE}/run.rrd: folder {NOWHERE} does not exist"),
    (f"fly --policy ddqn_landing --result-json {NOWHERE}/r.json", U, f"folder {NOWHERE} does not exist"),
    (f"demo --out-dir {NOWHERE}/demo", U, f"folder {NOWHERE} does not exist"),
    ("demo --out-dir a_file", U, "--out-dir a_file: a file, not a folder"),
    (f"eval --policy ddqn_landing --output {NOWHERE}/e.json", U, f"folder {NOWHERE} does not exist"),
    ("benchmark --out-dir a_file", U, "--out-dir a_file: a file, not a folder"),
    ("world-demo --out-dir a_file", U, "--out-dir a_file: a file, not a folder"),
    ("fly --policy ddqn_landing --param CMP_MKR_ACQ_T=abc", U, "CMP_MKR_ACQ_T = 'abc': must be a number"),
    ("fly --policy ddqn_landing --param NOPE=1", U, "unknown failsafe parameter 'NOPE'"),
    ("fly --policy ddqn_landing --connect serial:///dev/ttyNOPE:57600", U, "serial device /dev/ttyNOPE does not exist"),
    ("fly --policy ddqn_landing --connect nonsense", U, "expected a MAVSDK URL"),
    ("sitl --speed -1", U, "sitl.speed = -1.0"),
    (f"sitl --ulog {NOWHERE}/flight.ulg", U, f"--ulog {NOWHERE}/flight.ulg: folder {NOWHERE} does not exist"),
    (f"fly --policy ddqn_landing --tlog {NOWHERE}/f.tlog", U, f"--tlog {NOWHERE}/f.tlog: folder {NOWHERE} does not exist"),
    ("fly --policy ddqn_landing --connect tcpout://127.0.0.1:5760 --tlog f.tlog", U, "--tlog needs a udpin://"),
    ("fly --policy ddqn_landing --telemetry f.tlog", U, "--telemetry replays a flight's .tlog with --offline"),
    ("fly --policy ddqn_landing --save-video f.mp4", U, "--save-video f.mp4: use a .mkv or .avi file"),
    ("demo --instance {busy}", R, "are in use"),
    ("fly --policy ddqn_landing --connect udpin://127.0.0.1:{free} --connect-timeout 2 --save never.rrd", L,
     "no autopilot heartbeat"),
]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_inputs")
    (d / "corrupt.json").write_text("not json")
    (d / "bad.toml").write_text("[wind\nspeed_mps = 1\n")
    (d / "wind.toml").write_text("[wind]\nspeed_mps = 1e6\n")
    (d / "badrecipe.toml").write_text('name = "x"\nbogus = 1\n[[stage]]\nname = "a"\nconfig = "nope.toml"\n')
    (d / "a_folder").mkdir()
    (d / "a_file").write_text("")
    (d / "empty.rrd").write_text("")
    return d


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(argv: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    return subprocess.run([sys.executable, "-m", "mavland", *argv.split()], cwd=cwd, capture_output=True, text=True, timeout=120, env=env)


def test_every_command_gives_the_same_code_and_one_line_for_the_same_bad_input(scratch):
    assert not os.path.exists(NOWHERE)
    busy = next_instance()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a port of that instance held, as a running SITL would
    holder.bind(("0.0.0.0", bound_ports(busy)[0]))
    try:
        free = _free_udp_port()
        lines = {c[0]: c[0].format(busy=busy, free=free) for c in CASES}
        with ThreadPoolExecutor(2) as pool:
            results = dict(zip(lines, pool.map(lambda k: _run(lines[k], scratch), lines)))
    finally:
        holder.close()
    rows, wrong = [], []
    for argv, code, needle in CASES:
        r = results[argv]
        prog = "mavland " + argv.split()[0]
        if code == ExitCode.USAGE or argv.startswith("demo"):  # found before any work: the command's own error line
            errs = [ln for ln in r.stderr.splitlines() if ": error: " in ln]
            one = len(errs) == 1 and errs[0].startswith(f"{prog}: error: ")
        else:  # found while trying to fly: logged once at ERROR (a flight log's line)
            errs = [ln for ln in r.stderr.splitlines() if " ERROR " in ln and needle in ln]
            one = len(errs) == 1
        ok = r.returncode == code and "Traceback" not in r.stderr + r.stdout and one and needle in errs[0]
        if not ok:
            wrong.append(f"{argv}: exit {r.returncode} (want {int(code)}), stderr: {r.stderr[-600:]!r}")
        msg = re.sub(r"^\S+ \S+ ERROR \S+: ", "", errs[0] if errs else r.stderr.strip()[-200:])  # no log timestamp
        for value, name in ((f"udpin://127.0.0.1:{free}", "udpin://127.0.0.1:{free}"), (f"instance {busy}", "instance {busy}"),
                            (f"[{bound_ports(busy)[0]}]", "[{port}]")):
            msg = msg.replace(value, name)  # the table holds what does not change from run to run
        rows.append((argv, int(r.returncode), msg))
    assert not os.path.exists(NOWHERE), f"a command created {NOWHERE}"
    assert not (scratch / "never.rrd").exists(), "a flight that never connected left a recording"
    assert "waiting for an autopilot's heartbeat" in results[CASES[-1][0]].stderr  # the countdown, not silence
    assert wrong == [], "\n".join(wrong)
    _check_doc_table(rows)


def _check_doc_table(rows: list[tuple[str, int, str]]) -> None:
    def cell(s: str) -> str:
        s = s if len(s) <= 170 else s[:167] + "..."
        return s.replace("|", "\\|")

    table = "\n".join(["| command | exit | the one line it prints |", "|---|---|---|",
                       *(f"| `mavland {argv}` | {code} | {cell(msg)} |" for argv, code, msg in rows)])
    text = DOC.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, f"{DOC} lacks the table markers"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    want = f"{head}{BEGIN}\n{table}\n{END}{tail}"
    if os.environ.get("MAVLAND_WRITE_DOCS") == "1":
        DOC.write_text(want, encoding="utf-8")
    assert text == want, "docs/CLI.md's bad-input table is not what the commands print: MAVLAND_WRITE_DOCS=1 rewrites it"


def test_help_of_every_command_ends_with_the_exit_codes():
    from mavland.cli import COMMANDS

    for name in COMMANDS:
        r = subprocess.run([sys.executable, "-m", "mavland", name, "--help"], cwd=ROOT, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, (name, r.stderr)
        assert "exit codes (the same in every command" in r.stdout and "LINK_LOST" in r.stdout, name
    r = subprocess.run([sys.executable, "-m", "sitl", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert "exit codes (the same in every command" in r.stdout


def test_old_spellings_work_for_one_version_with_one_warning(tmp_path):
    from mavland.cli import build_parser

    for argv, dest, value, old in (
            (["benchmark", "--sitl-speed", "2", "--sitl-realtime", "--out", "x"], "speed", 2.0, "--sitl-speed"),
            (["benchmark", "--sitl-realtime"], "lockstep", "off", "--sitl-realtime"),
            (["benchmark", "--out", "x"], "out_dir", "x", "--out"),
            (["demo", "--no-lockstep"], "lockstep", "off", "--no-lockstep"),
            (["sweep", "s.toml", "--num-cpus", "3"], "workers", 3, "--num-cpus"),
            (["sweep", "s.toml", "--out", "x"], "out_dir", "x", "--out"),
            (["sitl", "--config", "w.toml"], "world", "w.toml", "--config"),
            (["sitl", "--summary-json", "s.json"], "result_json", "s.json", "--summary-json"),
            (["export", "--checkpoint", "c.pt", "--out", "p/x"], "output", "p/x", "--out")):
        import contextlib
        import io

        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            args = build_parser(argv[0]).parse_args(argv)
        assert getattr(args, dest) == value, (argv, getattr(args, dest))
        assert f"warning: {old} is deprecated" in err.getvalue(), (argv, err.getvalue())
    args = build_parser("sitl").parse_args(["sitl", "--lockstep"])  # a bare --lockstep is on, as it always was
    assert args.lockstep == "on"
    args = build_parser("eval").parse_args(["eval", "--controller", "oracle", "-q"])  # -q after the command
    assert args.quiet is True


def test_a_reader_that_goes_away_is_not_an_error():
    """`mavland card X | head -1`: the pipe closes before the command is done writing; exit 0, no traceback."""
    p = subprocess.Popen([sys.executable, "-m", "mavland", "card", "ddqn_landing", "--json"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=dict(os.environ, OMP_WAIT_POLICY="PASSIVE"))
    p.stdout.close()  # the reader is gone before the first line
    _, err = p.communicate(timeout=120)
    assert p.returncode == ExitCode.OK and b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()[-2000:]
