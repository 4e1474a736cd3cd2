"""Read a flight recording (.rrd) back: entities, per-entity time series, the flight summary.

Uses rerun 0.41's chunk reader (`rerun.chunk.RrdReader`); no viewer, no server.

A recording cut short (the companion SIGKILLed, a power cut, a full disk) is read up to its last
complete, decodable chunk and marked `truncated`: rerun's reader refuses the whole file when its
last frame is cut (`RuntimeError: Failed to read RRD file ...: Failed to decode frame: Message
payload ... exceeds file size`), so the complete frames are copied to a temporary file and read
from there; a chunk that does not decode ends the read. A flight is `complete` only with its
flight summary (written at the end of every flight) in a file that was closed (has rerun's footer).
"""

from __future__ import annotations

import json
import math
import struct
import tempfile
import warnings
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavland.companion.rerun_log import TIMELINE

__all__ = ["Recording", "NotARecordingError", "check_recording_file", "read_recording", "summarize"]

# The .rrd framing (rerun's re_log_encoding, the "RRF2" files of rerun 0.2x-0.41): a 12-byte file header
# (FourCC, version, options), then frames of a MessageHeader (kind u64, payload length u64, little endian)
# and the payload. Kinds: 0 End (its payload is the footer), 1 SetStoreInfo, 2 ArrowMsg, 3 BlueprintActivation.
# Only used to find where the complete frames of a cut file end; rerun decodes everything.
RRD_FOURCC = b"RRF2"
_FILE_HEADER_BYTES = 12
_FRAME_HEADER = struct.Struct("<QQ")
_FRAME_KINDS = (0, 1, 2, 3)
_KIND_END = 0


class NotARecordingError(ValueError):
    """The file is not a rerun recording (.rrd). Its message is one line naming the file."""


def check_recording_file(p: Path) -> None:
    """Raise NotARecordingError unless `p` starts like an .rrd (rerun's FourCC); reads 12 bytes."""
    p = Path(p)
    with p.open("rb") as f:
        head = f.read(_FILE_HEADER_BYTES)
    if not head:
        raise NotARecordingError(f"{p} is empty, not a rerun recording (.rrd): nothing was recorded")
    if head[:4] != RRD_FOURCC:
        raise NotARecordingError(f"{p} is not a rerun recording (.rrd): it starts with {head[:4]!r}, not {RRD_FOURCC!r}")


def _complete_prefix(p: Path) -> int:
    """Bytes of `p` from its start to the end of its last complete frame (the file header alone if none)."""
    size = p.stat().st_size
    with p.open("rb") as f:
        off = _FILE_HEADER_BYTES
        while off + _FRAME_HEADER.size <= size:
            f.seek(off)
            kind, length = _FRAME_HEADER.unpack(f.read(_FRAME_HEADER.size))
            end = off + _FRAME_HEADER.size + length
            if kind not in _FRAME_KINDS or end > size:
                break  # a frame cut short (or garbage): the complete part ends here
            off = end
            if kind == _KIND_END:
                break
    return min(off, size)


def _copy_prefix(src: Path, dst: Path, n: int) -> None:
    with src.open("rb") as fi, dst.open("wb") as fo:
        left = n
        while left > 0:
            buf = fi.read(min(left, 1 << 20))
            if not buf:
                break
            fo.write(buf)
            left -= len(buf)


def _open_chunks(p: Path):
    """An iterator over the chunks of the first recording store of `p`.

    rerun raises RuntimeError here when its scan of the frames meets one cut short, ValueError when there is
    no recording store.
    """
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        # rerun warns that a file without a footer is a "legacy format"; here that means cut short: `truncated` says it
        warnings.filterwarnings("ignore", message=r"RRD file has no footer")
        return iter(RrdReader(p).stream())


def _has_footer(p: Path) -> bool:
    from rerun_bindings import check_for_rrd_footer

    return bool(check_for_rrd_footer(str(p)))


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


@dataclass
class Recording:
    path: Path
    entities: dict[str, set[str]] = field(default_factory=dict)  # entity -> component columns
    scalars: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # entity -> [(t, v)]
    texts: dict[str, list[tuple[float | None, str, str | None]]] = field(default_factory=dict)  # entity -> [(t, text, level)]
    summary: dict | None = None
    images: int = 0
    t_min: float = math.nan
    t_max: float = math.nan
    truncated: bool = False  # cut short: no footer (never closed), a partial last frame, or a chunk that did not decode
    read_error: str | None = None  # why reading stopped early (one line), if it did

    @property
    def complete(self) -> bool:
        """The whole flight: its summary (written at the end of every flight) in a file that was closed."""
        return self.summary is not None and not self.truncated


def _flat(v):
    while isinstance(v, list) and len(v) == 1:
        v = v[0]
    return v


def read_recording(path: str | Path) -> Recording:
    """Every complete chunk of `path`; a file cut short is read up to where it breaks and marked `truncated`.

    Raises FileNotFoundError (no such file) or NotARecordingError (empty, or not an .rrd at all).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording {p} is a folder, not a recording" if p.is_dir() else f"recording {p} does not exist")
    check_recording_file(p)
    rec = Recording(p)
    footer = _has_footer(p)
    rec.truncated = not footer
    try:
        it = _open_chunks(p)
    except RuntimeError as exc:  # rerun's frame scan met a frame cut short (see the module docstring)
        n = _complete_prefix(p)
        if n >= p.stat().st_size:  # every frame is whole: not cut short, this rerun cannot decode it
            raise NotARecordingError(f"{p}: rerun cannot read this recording: {_one_line(exc)}") from exc
        rec.truncated, rec.read_error = True, _one_line(exc)
        with tempfile.TemporaryDirectory(prefix="mavland-rrd-") as tmp:
            cut = Path(tmp) / p.name
            _copy_prefix(p, cut, n)
            try:
                it = _open_chunks(cut)
            except (RuntimeError, ValueError) as exc2:  # no complete frame decodes / no recording store: nothing to read
                rec.read_error = _one_line(exc2)
                return rec
            _read_chunks(it, rec)  # the stream is lazy: read it while the copy exists
        return rec
    except ValueError as exc:  # no recording store in the file
        if footer:  # a closed file without a recording: a blueprint, say
            raise NotARecordingError(f"{p} holds no recording store (a blueprint?), not a flight recording") from exc
        rec.read_error = _one_line(exc)  # cut before the recording store was announced
        return rec
    _read_chunks(it, rec)
    return rec


def _chunks(it, rec: Recording):
    """The chunks of `it` up to the first that does not decode (that one ends the read: `rec.truncated`)."""
    while True:
        try:
            ch = next(it)
        except StopIteration:
            return
        except RuntimeError as exc:  # rerun: a frame whose payload does not decode (codec / protobuf / arrow error)
            rec.truncated, rec.read_error = True, _one_line(exc)
            return
        yield ch


def _read_chunks(it, rec: Recording) -> None:
    ents: dict[str, set[str]] = defaultdict(set)
    scal: dict[str, list] = defaultdict(list)
    texts: dict[str, list] = defaultdict(list)
    tmin, tmax = math.inf, -math.inf
    for ch in _chunks(it, rec):
        ent = ch.entity_path
        rb = ch.to_record_batch()
        names = rb.schema.names
        comps = [n for n in names if ":" in n]
        ents[ent].update(comps)
        ts = None
        if TIMELINE in names:
            col = rb.column(TIMELINE).cast("int64").to_numpy(zero_copy_only=False)
            ts = col.astype(np.float64) * 1e-9
            if len(ts):
                tmin, tmax = min(tmin, float(np.nanmin(ts))), max(tmax, float(np.nanmax(ts)))
        for c in comps:
            arch, _, comp = c.partition(":")
            if c == "Scalars:scalars":
                vals = rb.column(c).to_pylist()
                for i, v in enumerate(vals):
                    v = _flat(v)
                    if v is not None and ts is not None:
                        scal[ent].append((float(ts[i]), float(v)))
            elif c in ("TextLog:text", "TextDocument:text"):
                vals = rb.column(c).to_pylist()
                lv = rb.column("TextLog:level").to_pylist() if "TextLog:level" in names else [None] * len(vals)
                for i, v in enumerate(vals):
                    v = _flat(v)
                    if v is None:
                        continue
                    texts[ent].append((None if ts is None else float(ts[i]), str(v), _flat(lv[i])))
            elif c == "EncodedImage:blob":
                rec.images += rb.num_rows
    for k in scal:
        scal[k].sort()
    for k in texts:
        texts[k].sort(key=lambda x: -1 if x[0] is None else x[0])
    rec.entities = dict(ents)
    rec.scalars = dict(scal)
    rec.texts = dict(texts)
    if "/flight/summary" in rec.texts and rec.texts["/flight/summary"]:
        try:
            rec.summary = json.loads(rec.texts["/flight/summary"][-1][1])
        except ValueError:
            rec.summary = None
    rec.t_min, rec.t_max = (tmin, tmax) if tmin <= tmax else (math.nan, math.nan)


def summarize(rec: Recording) -> dict:
    """What the flight did, from the recording alone.

    `complete`: the recording holds the whole flight (`Recording.complete`). `outcome`: the flight summary's,
    or "incomplete" when the recording has no flight summary (the companion was killed or lost power).
    `touchdown_error_m`: the summary's, and only when the flight touched down (`touched_down` in the summary;
    a recording from before that key: when the outcome is "landed"); otherwise None.
    `touchdown_error_from_trajectory_m`: the LAST `/vehicle/horizontal_error_m` sample, wherever the vehicle
    was when the recording ends (in the air after a kill or a link loss); a touchdown only if it touched down.
    """
    acts = [int(round(v)) for _, v in rec.scalars.get("/policy/action", []) if v >= 0]
    hist = [acts.count(i) for i in range(9)]
    events = rec.texts.get("/events", [])
    failsafes = [{"t_s": round(t, 2) if t is not None else None, "level": lv, "text": txt}
                 for t, txt, lv in events if txt.startswith("failsafe") or (lv in ("WARN", "ERROR"))]
    s = rec.summary or {}
    err = rec.scalars.get("/vehicle/horizontal_error_m", [])
    td_traj = round(err[-1][1], 4) if err else None  # the last true position recorded: not a touchdown unless it touched down
    if rec.summary is None:
        outcome, touched = "incomplete", False
    else:
        outcome = s.get("outcome")
        touched = bool(s["touched_down"]) if "touched_down" in s else outcome == "landed"  # older recordings: no key
    lat = [v for _, v in rec.scalars.get("/timing/latency_ms", [])]
    return {
        "recording": str(rec.path),
        "complete": rec.complete,
        "truncated": rec.truncated,
        "read_error": rec.read_error,
        "duration_s": round(rec.t_max - rec.t_min, 2) if math.isfinite(rec.t_max - rec.t_min) else None,
        "sim_time_s": [round(rec.t_min, 2), round(rec.t_max, 2)] if math.isfinite(rec.t_min) else None,
        "outcome": outcome,
        "touched_down": touched,
        "touchdown_error_m": s.get("touchdown_error_m", td_traj) if touched else None,
        "touchdown_error_from_trajectory_m": td_traj,
        "decisions": len(rec.scalars.get("/setpoint/vx", [])),  # one setpoint per decision (policy or controller)
        "policy_actions": len(acts),
        "action_histogram": hist,
        "failsafes": failsafes,
        "camera_frames": rec.images,
        "latency_ms_p50": round(float(np.percentile(lat, 50)), 3) if lat else None,
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 3) if lat else None,
        "entities": sorted(rec.entities),
    }
