"""The durable tools (benchmarks, reports, the ground generator), run from a set-up checkout's root as modules:
`.venv/bin/python -m tools.NAME --help` (the installed packages, no sys.path edits). Not shipped in the wheel."""
