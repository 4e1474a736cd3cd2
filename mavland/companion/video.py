"""The camera frames a flight decided on, as a video a replay can fly again (`mavland fly --save-video FILE`).

Each frame the policy or controller decided on in DESCEND is written, as the camera source delivered it (before
any crop or resize), to FILE in FFV1 (lossless: `.mkv` or `.avi`), at the decision rate. Beside it,
`FILE.frames.json` holds what the pixels cannot: each frame's sim time (`frames_t_s`, the autopilot's boot
clock in a SITL flight), the source's field of view and colour order. `mavland fly --offline --camera FILE
--telemetry FLIGHT.tlog` reads both: the frames, and for each the autopilot's telemetry at that time from the
flight's .tlog.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np

from mavkit.atomic import atomic_write_text

log = logging.getLogger(__name__)

__all__ = ["VideoRecorder", "SIDECAR_SCHEMA", "sidecar_path", "read_sidecar", "video_path_problem", "VIDEO_SUFFIXES"]

SIDECAR_SCHEMA = "mavland.video_frames/1"
VIDEO_SUFFIXES = (".mkv", ".avi")  # containers OpenCV's FFV1 writer supports


def sidecar_path(video: str | Path) -> Path:
    return Path(f"{video}.frames.json")


def video_path_problem(path: str | None) -> str | None:
    """Why `--save-video PATH` cannot be written, or None."""
    from mavkit.cli_args import output_file_problem

    if path is None:
        return None
    if Path(path).suffix.lower() not in VIDEO_SUFFIXES:
        return (f"--save-video {path}: use a {' or '.join(VIDEO_SUFFIXES)} file (lossless FFV1, so a replay sees the "
                "pixels the flight saw)")
    return output_file_problem(path, "--save-video")


def read_sidecar(video: str | Path) -> dict | None:
    """The frames' record beside a video, or None when there is none; ValueError when it is not one."""
    p = sidecar_path(video)
    if not p.exists():
        return None
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: not a frames record ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SIDECAR_SCHEMA or not isinstance(doc.get("frames_t_s"), list):
        raise ValueError(f"{p}: not a {SIDECAR_SCHEMA} frames record")
    return doc


class VideoRecorder:
    """Writes frames (RGB or BGR, colour or grey) losslessly and their sim times to the sidecar on `close`."""

    def __init__(self, path: str | Path, fps: float, hfov_deg: float | None, source: str) -> None:
        self.path, self.fps, self.hfov_deg, self.source = Path(path), float(fps), hfov_deg, source
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None
        self._color = True
        self.frames_t_s: list[float] = []
        self.failed: str | None = None  # why the video stopped early

    def write(self, image: np.ndarray, t_s: float, bgr: bool) -> None:
        """Add a frame. A failure (a full disk, a frame of another size) is logged once and ends the video; the
        flight it records goes on (the frames so far and their record stay)."""
        if self.failed:
            return
        try:
            self._write(image, t_s, bgr)
        except (OSError, ValueError, cv2.error) as exc:
            self.failed = str(exc)
            log.error("--save-video %s: %s; the video stops here (%d frames), the flight goes on", self.path, exc,
                      len(self.frames_t_s))

    def _write(self, image: np.ndarray, t_s: float, bgr: bool) -> None:
        h, w = image.shape[:2]
        if self._writer is None:
            self._color = image.ndim == 3
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"FFV1"), self.fps, (w, h), self._color)
            if not self._writer.isOpened():
                raise OSError(f"--save-video {self.path}: OpenCV cannot write FFV1 here")
            self._size = (w, h)
        if (w, h) != self._size:
            raise ValueError(f"--save-video: frame size changed from {self._size} to {(w, h)}")
        img = image if (not self._color or bgr) else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        self._writer.write(np.ascontiguousarray(img))
        self.frames_t_s.append(round(float(t_s), 6))

    def close(self) -> None:
        if self._writer is None:
            return
        self._writer.release()
        self._writer = None
        doc = {"schema": SIDECAR_SCHEMA, "video": self.path.name, "fps": self.fps, "size": list(self._size or ()),
               "hfov_deg": self.hfov_deg, "source": self.source, "frames_t_s": self.frames_t_s}
        atomic_write_text(sidecar_path(self.path), json.dumps(doc) + "\n")
