"""Atomic file writes: a reader (another process, a later run after a kill) sees the old file or the new one,
never half of one. The one home for it; torch-free, so the SITL, the benchmark, the trainer and the companion all use it."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file (mkstemp's own is 0600), read once at import


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Call `write(fh)` on a uniquely named temporary file in `path`'s folder, fsync it and rename it over `path`
    (two writers of one path each rename a whole file; the last one wins). On any exception, or a signal's
    exception, the temporary file is removed and `path` keeps what it held."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), _FILE_MODE)
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """`atomic_write` of `text`."""
    data = text.encode(encoding)
    atomic_write(path, lambda fh: fh.write(data))


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """`atomic_write` of `data`."""
    atomic_write(path, lambda fh: fh.write(data))
