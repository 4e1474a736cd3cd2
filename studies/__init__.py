"""One-off studies, each answering one question (README.md lists them); run from a set-up checkout's root:
`.venv/bin/python -m studies.NAME --help`. Not shipped in the wheel."""
