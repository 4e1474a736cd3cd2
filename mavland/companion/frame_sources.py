"""Camera frame sources behind one small interface.

    src = open_frame_source("sim", world=..., ground_truth=feed)   # or "0", "video.mp4", "rtsp://..."
    frame = await src.frame_at(t_s, timeout_s)    # Frame | None (None: no frame in time = stale)
    src.hfov_deg, src.bgr                          # what preprocess needs to crop/convert
    src.close()

* `SimCamera`: renders with `mavsim.render.CameraRenderer` from the TRUE pose in the SITL's
  ground-truth stream at the frame's sim timestamp, with the world's camera and scene (the same
  `WorldConfig` the SITL was started with, so both see one world). It also answers the policy's
  own view test (`marker_visible`: the training env's marker-lost rule on the true pose).
  The camera is the world's (84x84 RGB by default; the frame stacker resizes it to the card's input, 48 px
  grey for the shipped ddqn_landing) unless the flight asks for another one:
  a classical controller declares its `required_camera` (aruco-pbvs: the same FOV and mount at
  640x640) and gets grey frames (`gray=True`), from the same true pose at the same sim time.
  Faults for tests: `occlude` windows (a grey patch over the marker pad) and `stall` windows (no
  new frames), in sim seconds after `fault_t0`.
* `OpenCVSource`: `cv2.VideoCapture` on a device index, a file or a URL, optional OpenCV
  calibration (camera_matrix / distortion_coefficients YAML): frames are undistorted and the
  horizontal FOV comes from the calibration, so `mavland.observation.preprocess` crops to the
  policy's FOV. Timestamps: the file's position (CAP_PROP_POS_MSEC) for files (offline replay:
  a recorded video drives the pipeline at its own clock), the receive clock for live sources.
  Marker visibility from a cv2.aruco detector on the full frame.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import cv2
import numpy as np

from mavsim.lens import Undistorter, load_calibration
from mavsim.pad_motion import to_pad_frame

__all__ = ["Frame", "FrameSource", "SimCamera", "OpenCVSource", "Fault", "parse_faults", "load_calibration", "open_frame_source"]


@dataclass
class Frame:
    image: np.ndarray  # (H, W, 3) RGB (or BGR when the source says bgr) uint8; (H, W) for a grey source
    t_s: float  # capture time (sim time for the sim camera)
    marker_visible: bool | None = None  # None: the source cannot tell
    truth: object | None = None  # the true pose it was rendered from (sim only)
    wall_s: float = 0.0


class FaultKind(StrEnum):
    OCCLUDE = "occlude"  # something covers the pad: the marker is not visible
    STALL = "stall"  # the camera stops delivering new frames


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    start_s: float
    duration_s: float

    def active(self, t_rel: float) -> bool:
        return self.start_s <= t_rel < self.start_s + self.duration_s


def parse_faults(items: list[str] | None) -> list[Fault]:
    """`["occlude@3:2.5", "stall@8:1"]` -> faults (sim seconds after the policy starts)."""
    out = []
    for it in items or []:
        try:
            kind, rest = it.split("@", 1)
            a, b = rest.split(":", 1)
            f = Fault(FaultKind(kind.strip().lower()), float(a), float(b))
        except ValueError:
            raise ValueError(f"fault {it!r}: expected KIND@START:DURATION with KIND occlude or stall, e.g. occlude@3:2") from None
        if not (math.isfinite(f.start_s) and math.isfinite(f.duration_s) and f.start_s >= 0 and f.duration_s > 0):
            raise ValueError(f"fault {it!r}: kind must be occlude or stall, start >= 0, duration > 0")
        out.append(f)
    return out


class FrameSource:
    hfov_deg: float | None = None
    bgr: bool = False
    gray: bool = False  # frames are (H, W) grey
    name: str = "source"
    faults: list[Fault]
    fault_t0: float | None = None  # sim time the fault windows count from

    async def frame_at(self, t_s: float, timeout_s: float) -> Frame | None:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass

    def fault_active(self, kind: FaultKind, t_s: float) -> bool:
        if self.fault_t0 is None:
            return False
        return any(f.kind == kind and f.active(t_s - self.fault_t0) for f in self.faults)


class SimCamera(FrameSource):
    """Renders the world's camera from the SITL's true pose at each decision's sim time."""

    name = "sim"

    def __init__(self, world, ground_truth, faults: list[Fault] | None = None, marker_lost_rule: str = "center",
                 camera=None, gray: bool = False, effects=None) -> None:
        from mavsim.lens import make_renderer
        from mavsim.render import Scene

        self.world = world
        self.gt = ground_truth
        self.motion = world.pad_motion  # a moving pad: rendered from its frame (mavsim.pad_motion.to_pad_frame)
        if self.motion.drawn:
            raise ValueError(f"world: [pad_motion] {', '.join(self.motion.drawn)} = \"random\" is drawn per episode "
                             "in-process; a flight's world file needs values")
        self._centre = (float(world.marker.centre_ne_m[0]), float(world.marker.centre_ne_m[1]))
        cam = world.camera if camera is None else camera
        self.camera = cam
        self.gray = bool(gray)
        self.renderer = make_renderer(cam, Scene.cached(world.marker, world.ground), channels=1 if self.gray else 3)
        self.hfov_deg = cam.effective_hfov_deg
        self.faults = list(faults or [])
        self.rule = marker_lost_rule
        self._last: Frame | None = None
        self.effects = None  # mavsim.image_effects.ImageEffects: the training env's image effects, frame by frame
        if effects is not None:
            from mavsim.image_effects import ImageEffects

            cfg, seed = effects
            self.effects = ImageEffects(cfg, np.random.default_rng(seed))

    async def frame_at(self, t_s: float, timeout_s: float) -> Frame | None:
        pose = await self.gt.wait_until(t_s, timeout_s)
        if pose is None:
            return None
        if self.fault_active(FaultKind.STALL, pose.t_s):
            return self._last  # the camera stalls: the newest frame stays the old one
        p, q = to_pad_frame(pose.pos_ned_m, pose.quat_wxyz, pose.t_s, self._centre, self.motion)
        if self.gray:
            img = self.renderer.render_gray(p, q)
        else:
            img = self.renderer.render_rgb(p, q)
        visible = self.renderer.marker_in_view(p, q, self.rule)
        if self.effects is not None:  # as LandingEnv: on the rendered frame, before anything else sees it
            img = self.effects.apply(img)
        if self.fault_active(FaultKind.OCCLUDE, pose.t_s):
            self._occlude(img, pose)
            visible = False
        self._last = Frame(img, pose.t_s, visible, pose, time.perf_counter())
        return self._last

    def _occlude(self, img: np.ndarray, pose) -> None:
        pad = self.renderer.scene.pad_corners_ned
        p, q = to_pad_frame(pose.pos_ned_m, pose.quat_wxyz, pose.t_s, self._centre, self.motion)
        uv, front = self.renderer.project_points_ned(pad, p, q)
        if not np.all(front):
            return
        c = uv.mean(axis=0)
        poly = np.round(c + 1.3 * (uv - c)).astype(np.int32)  # a cover a bit larger than the pad
        cv2.fillConvexPoly(img, poly, 92 if img.ndim == 2 else (96, 92, 84))


class OpenCVSource(FrameSource):
    """cv2.VideoCapture (device index, file, URL); BGR frames, undistorted with a calibration."""

    name = "opencv"
    bgr = True

    def __init__(self, source: str, calibration: str | None = None, hfov_deg: float | None = None,
                 faults: list[Fault] | None = None, aruco_dict: str = "DICT_4X4_50", marker_id: int | None = 26) -> None:
        src: int | str = int(source) if source.isdigit() else source
        self.is_file = isinstance(src, str) and Path(src).is_file()
        self.cap = cv2.VideoCapture(src)
        if not self.cap.isOpened():
            raise ValueError(f"camera {source!r}: cv2.VideoCapture could not open it")
        self.source = source
        self.faults = list(faults or [])
        self.K = self.dist = None
        self.hfov_deg = hfov_deg
        w, h = int(self.cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self.cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._undistort = None
        if calibration:  # undistorted to a centred pinhole camera (mavsim.lens), which `preprocess` crops to the policy's FOV
            self.K, self.dist, size = load_calibration(calibration)
            if w <= 0 or h <= 0:
                w, h = size or (int(round(2 * self.K[0, 2] + 1)), int(round(2 * self.K[1, 2] + 1)))
            if size is not None and size != (w, h):
                raise ValueError(f"calibration {calibration} is for {size[0]}x{size[1]} frames; {source!r} gives {w}x{h}")
            self._undistort = Undistorter(self.K, self.dist, (w, h))
            self.K, self.dist = self._undistort.K, np.zeros(5)  # what the frames it delivers have
            self.hfov_deg = self._undistort.hfov_deg
        self.frame_size = (w, h) if w > 0 and h > 0 else None
        self._t0 = time.perf_counter()
        self._eof = False
        self._last: Frame | None = None
        self._pending: tuple[float, np.ndarray] | None = None
        self.frames_read = 0
        d = getattr(cv2.aruco, aruco_dict)
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(d), cv2.aruco.DetectorParameters())
        self.marker_id = marker_id

    def _read(self) -> tuple[float, np.ndarray] | None:
        ok, img = self.cap.read()
        if not ok:
            self._eof = True
            return None
        self.frames_read += 1
        if self.is_file:
            t = self.cap.get(cv2.CAP_PROP_POS_MSEC) * 1e-3
        else:
            t = time.perf_counter() - self._t0
        if self._undistort is not None:
            img = self._undistort(img)
        return t, img

    @property
    def eof(self) -> bool:
        return self._eof

    def marker_visible(self, img_bgr: np.ndarray) -> bool:
        corners, ids, _ = self._detector.detectMarkers(img_bgr)
        if ids is None:
            return False
        return self.marker_id is None or int(self.marker_id) in ids.reshape(-1).tolist()

    async def frame_at(self, t_s: float, timeout_s: float) -> Frame | None:
        """Files: the newest frame with timestamp <= t_s (frames in between are skipped, as a
        live camera's are). Live: the next frame read (its receive time)."""
        if self.is_file:
            got = self._last
            while True:
                nxt = self._pending or self._read()
                self._pending = None
                if nxt is None:
                    break
                if nxt[0] > t_s + 1e-6:
                    self._pending = nxt
                    break
                got = Frame(nxt[1], nxt[0], None, None, time.perf_counter())
            if got is None:
                return None
            if got is not self._last and not self.fault_active(FaultKind.STALL, got.t_s):
                got.marker_visible = self.marker_visible(got.image)
                self._last = got
            return self._last
        loop = asyncio.get_running_loop()
        nxt = await asyncio.wait_for(loop.run_in_executor(None, self._read), timeout_s)
        if nxt is None:
            return self._last
        f = Frame(nxt[1], nxt[0], None, None, time.perf_counter())
        f.marker_visible = self.marker_visible(f.image)
        self._last = f
        return f

    def close(self) -> None:
        self.cap.release()


def open_frame_source(spec: str, *, world=None, ground_truth=None, calibration: str | None = None,
                      faults: list[Fault] | None = None, hfov_deg: float | None = None, camera=None,
                      gray: bool = False, effects=None) -> FrameSource:
    """`camera` / `gray` (sim only): render this CameraConfig instead of the world's, in grey;
    `effects` (sim only): (ImageEffectsConfig, seed) applied to every rendered frame."""
    if spec == "sim":
        if world is None or ground_truth is None:
            raise ValueError("the sim camera needs the world config and the SITL ground-truth feed")
        return SimCamera(world, ground_truth, faults, camera=camera, gray=gray, effects=effects)
    return OpenCVSource(spec, calibration=calibration, hfov_deg=hfov_deg, faults=faults,
                        aruco_dict=world.marker.dictionary if world is not None else "DICT_4X4_50",
                        marker_id=world.marker.marker_id if world is not None else 26)
