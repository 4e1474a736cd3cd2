"""The policy's observation: camera frame -> policy input, and the 4-frame stack.

Torch- and gymnasium-free: the training env (`mavland.landing_env`) and the companion app both
build observations with `preprocess` and `FrameStacker` from this module, so a policy sees the
same pixels in training and in flight for the same camera image.

Layout (channel-first, frames stacked along the channel axis; what a torch Conv2d takes
directly, with no permute/reshape, after `x.float() / 255`):

    obs.shape == (frame_stack * C, H, W), dtype uint8, values 0..255
    obs[k*C:(k+1)*C]  = frame k, k = 0 oldest ... frame_stack-1 newest (the current frame)
    C = 3 (R, G, B in that order) or C = 1 (BT.601 luma, cv2.COLOR_RGB2GRAY) when grayscale

so the default (84 px RGB, 4 frames) is (12, 84, 84) and grayscale 64 px is (4, 64, 64). The
newest frame alone is obs[-C:] (what a frame-once replay buffer stores). After a reset the first
frame fills all slots (the stack is never padded with zeros).

Image orientation: the camera looks straight down; image "up" is the vehicle's nose (body +x),
image "right" is the vehicle's right (body +y).

Telemetry inputs (optional, `ObservationSpec.telemetry`; a documented deviation from the paper's
camera-only input, docs/TRAINING.md): a float32 vector of autopilot telemetry at the decision,
in SI units, built by `telemetry_vector` from what a companion gets over MAVLink (local NED
velocity, attitude, local position) and what the training env reads from the true state. With
telemetry the observation is a dict `{"frames": <the stack above>, "telemetry": (n,) float32}`
(`FRAMES_KEY`, `TELEMETRY_KEY`); without it, the plain stack array as before. The fields, their
order and their scales (the network divides by them) are `TELEMETRY_FIELDS`.

Memory below the marker's last full view (optional, `ObservationSpec.hold_below_m` > 0, a further
deviation, docs/TRAINING.md): once the descent passes below that height the oldest stack slot stops
moving and holds the newest frame taken at or above it, so the stack keeps the last view that showed
the whole marker while the newest three frames go on. `moved_fwd_m` / `moved_right_m` (history fields,
`HISTORY_FIELDS`) are the horizontal displacement from where the oldest slot's frame was taken to now,
from local position; the classical controller's "remember the target and integrate" as inputs. Both need
the vehicle's state at every push: `FrameStacker.push_state`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import cv2
import numpy as np

__all__ = [
    "ObservationSpec", "CARD_OBSERVATION_DEFAULTS", "preprocess", "FrameStacker", "LAYOUT", "SPEC_VERSION", "TELEMETRY_FIELDS",
    "FRAMES_KEY", "TELEMETRY_KEY", "HISTORY_FIELDS", "PAD_FIELDS", "hold_below", "telemetry_fields", "telemetry_vector", "split_observation", "stack_observations",
]

LAYOUT = "stack_chw"  # (frame_stack*C, H, W), oldest frame first, RGB or luma channels
SPEC_VERSION = 1
FRAMES_KEY, TELEMETRY_KEY = "frames", "telemetry"

# name -> (scale the network divides by, what it is). Velocities in the heading frame, the frame the
# actions command (mavland.actions: body forward/right, rotated by yaw only, PX4's BODY_NED).
TELEMETRY_FIELDS: dict[str, tuple[float, str]] = {
    "vel_fwd_mps": (0.3, "horizontal velocity along the nose (heading frame), m/s"),
    "vel_right_mps": (0.3, "horizontal velocity to the right (heading frame), m/s"),
    "vel_down_mps": (0.3, "vertical velocity, down positive, m/s"),
    "height_m": (3.0, "height above the take-off point (local NED -down), m"),
    "moved_fwd_m": (0.1, "displacement along the nose since the oldest stacked frame was taken (local position, "
                         "heading frame), m"),
    "moved_right_m": (0.1, "displacement to the right since the oldest stacked frame was taken, m"),
    "pad_vel_fwd_mps": (0.3, "the pad's velocity over ground along the nose (heading frame), as the camera's marker "
                             "track estimates it (mavland.pad_estimate; 0 before the first detection), m/s"),
    "pad_vel_right_mps": (0.3, "the pad's velocity over ground to the right (heading frame), the same estimate, m/s"),
    "pad_seen_s": (1.0, "seconds since the camera last detected the marker: the estimate's age (0 while seen; "
                        "mavland.pad_estimate.MAX_AGE_S before the first detection and at most that)"),
}
HISTORY_FIELDS = frozenset({"moved_fwd_m", "moved_right_m"})  # need the stack's positions: FrameStacker.push_state
PAD_FIELDS = frozenset({"pad_vel_fwd_mps", "pad_vel_right_mps", "pad_seen_s"})  # need the pad estimate (mavland.pad_estimate)


def telemetry_fields(value: Any, what: str = "observation.telemetry") -> tuple[str, ...]:
    """`value` as a tuple of distinct TELEMETRY_FIELDS names, or ValueError naming `what` (the one check)."""
    if isinstance(value, str) or not isinstance(value, (list, tuple)) or any(t not in TELEMETRY_FIELDS for t in value) \
            or len(set(value)) != len(value):
        raise ValueError(f"{what}: got {value!r}; a list of distinct names from {', '.join(TELEMETRY_FIELDS)}")
    return tuple(value)


# what a card written before telemetry inputs / held frames existed means by leaving these keys out
CARD_OBSERVATION_DEFAULTS: dict[str, Any] = {"telemetry": [], "hold_below_m": 0.0, "frame_interval": 1, "pad_flow": False}


def hold_below(value: Any, telemetry: tuple[str, ...], what: str = "observation.hold_below_m") -> float:
    """`value` as a held-frame height in [0, 10] m (0 = off), or ValueError naming `what`; a height > 0 needs
    the telemetry input height_m (the height that picks the held frame is the autopilot's). The one check."""
    h = value
    if isinstance(h, bool) or not isinstance(h, (int, float, np.integer, np.floating)) or not (math.isfinite(h) and 0.0 <= h <= 10.0):
        raise ValueError(f"{what}: got {h!r}; a height in [0, 10] m (0 = off)")
    if h > 0 and "height_m" not in telemetry:
        raise ValueError(f"{what} = {h}: needs the telemetry input height_m (the height that picks the held frame is "
                         "the autopilot's, in training and in flight)")
    return float(h)


def telemetry_vector(fields_: tuple[str, ...], vel_ned_mps, yaw_rad: float, pos_down_m: float,
                     moved_ne_m: tuple[float, float] | None = None,
                     pad_estimate: tuple[float, float, float] | None = None) -> np.ndarray:
    """The telemetry inputs `fields_` (names of TELEMETRY_FIELDS, in that order) as float32, from local
    NED velocity (m/s), yaw (rad) and local NED down position (m), for HISTORY_FIELDS the north / east
    displacement since the oldest stacked frame (`FrameStacker.push_state` passes it) and for PAD_FIELDS the pad
    estimate (its velocity north, east in m/s and its age in s; `mavland.pad_estimate`). The one conversion training and flight share; a
    non-finite input, or a history or pad field without its input, raises ValueError (a policy is never fed NaN or
    a made-up zero)."""
    vn, ve, vd = (float(v) for v in vel_ned_mps)
    vals = (vn, ve, vd, float(yaw_rad), float(pos_down_m))
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"telemetry not finite: vel_ned_mps={tuple(vel_ned_mps)}, yaw_rad={yaw_rad}, pos_down_m={pos_down_m}")
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    have = {"vel_fwd_mps": c * vn + s * ve, "vel_right_mps": -s * vn + c * ve, "vel_down_mps": vd, "height_m": -pos_down_m}
    if HISTORY_FIELDS.intersection(fields_):
        if moved_ne_m is None:
            raise ValueError(f"telemetry {sorted(HISTORY_FIELDS.intersection(fields_))} need the stack's positions "
                             "(FrameStacker.push_state)")
        mn, me = (float(v) for v in moved_ne_m)
        if not (math.isfinite(mn) and math.isfinite(me)):
            raise ValueError(f"telemetry not finite: moved_ne_m={tuple(moved_ne_m)}")
        have.update(moved_fwd_m=c * mn + s * me, moved_right_m=-s * mn + c * me)
    if PAD_FIELDS.intersection(fields_):
        if pad_estimate is None:
            raise ValueError(f"telemetry {sorted(PAD_FIELDS.intersection(fields_))} need the pad estimate (mavland.pad_estimate)")
        pn, pe, age = (float(v) for v in pad_estimate)
        if not (math.isfinite(pn) and math.isfinite(pe) and math.isfinite(age) and age >= 0):
            raise ValueError(f"telemetry not finite: pad_estimate={tuple(pad_estimate)}")
        have.update(pad_vel_fwd_mps=c * pn + s * pe, pad_vel_right_mps=-s * pn + c * pe, pad_seen_s=age)
    return np.array([have[f] for f in fields_], dtype=np.float32)


def stack_observations(obs_list: list[Any]) -> Any:
    """A batch from single observations: one stacked array, or a dict of stacked arrays with telemetry."""
    if obs_list and isinstance(obs_list[0], dict):
        return {FRAMES_KEY: np.stack([o[FRAMES_KEY] for o in obs_list]),
                TELEMETRY_KEY: np.stack([o[TELEMETRY_KEY] for o in obs_list])}
    return np.stack(obs_list)


def split_observation(obs: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(frames, telemetry or None) of one observation or a batch: a dict with telemetry, or a plain array."""
    if isinstance(obs, dict):
        return obs[FRAMES_KEY], obs[TELEMETRY_KEY]
    return obs, None


@dataclass(frozen=True)
class ObservationSpec:
    """Everything needed to turn camera frames into the policy input (JSON-able via to_dict)."""

    width_px: int = 84
    height_px: int = 84
    grayscale: bool = False
    frame_stack: int = 4
    hfov_deg: float = 60.0  # horizontal FOV of the policy image (after any crop)
    decision_rate_hz: float = 10.0  # one frame is pushed per decision
    telemetry: tuple[str, ...] = ()  # TELEMETRY_FIELDS names fed beside the frames; () = camera only (the paper)
    hold_below_m: float = 0.0  # > 0: the oldest slot holds the newest frame taken at or above this height; 0 = off
    frame_interval: int = 1  # decisions between stacked frames: the stack spans (frame_stack - 1) x this many decisions
    pad_flow: bool = False  # the pad estimate carries on from the pad's image motion below its last detection

    def __post_init__(self) -> None:
        object.__setattr__(self, "telemetry", telemetry_fields(self.telemetry))
        object.__setattr__(self, "hold_below_m", hold_below(self.hold_below_m, self.telemetry))
        for name in ("width_px", "height_px", "frame_stack", "frame_interval"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"observation.{name}: got {v!r}; must be a positive integer")
        if self.frame_interval > 1 and self.hold_below_m > 0:
            raise ValueError(f"observation.frame_interval = {self.frame_interval} and hold_below_m = {self.hold_below_m}: "
                             "choose one (a held frame stands in the plain stack's oldest)")
        for name in ("grayscale", "pad_flow"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"observation.{name}: got {getattr(self, name)!r}; must be true/false")
        if self.pad_flow and not self.needs_pad_estimate:
            raise ValueError(f"observation.pad_flow: the pad estimate's image motion needs its inputs in telemetry "
                             f"({', '.join(sorted(PAD_FIELDS))})")
        if not (isinstance(self.hfov_deg, (int, float)) and 0 < float(self.hfov_deg) < 180):
            raise ValueError(f"observation.hfov_deg: got {self.hfov_deg!r}; must be in (0, 180)")
        if not (isinstance(self.decision_rate_hz, (int, float)) and float(self.decision_rate_hz) > 0):
            raise ValueError(f"observation.decision_rate_hz: got {self.decision_rate_hz!r}; must be > 0")

    @property
    def needs_state(self) -> bool:
        """True when every push needs the vehicle's state (`FrameStacker.push_state`): a held frame, history or pad fields."""
        return self.hold_below_m > 0 or bool((HISTORY_FIELDS | PAD_FIELDS).intersection(self.telemetry))

    @property
    def needs_pad_estimate(self) -> bool:
        """True when the telemetry inputs hold the pad estimate's velocity (PAD_FIELDS, `mavland.pad_estimate`)."""
        return bool(PAD_FIELDS.intersection(self.telemetry))

    @property
    def channels(self) -> int:
        return 1 if self.grayscale else 3

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        return (self.channels, self.height_px, self.width_px)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.frame_stack * self.channels, self.height_px, self.width_px)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = asdict(self)
        d.update(
            spec_version=SPEC_VERSION,
            shape=list(self.shape),
            dtype="uint8",
            layout=LAYOUT,
            layout_doc="(frame_stack*C, H, W): frames oldest->newest along axis 0, frame_interval decisions apart; per "
            "frame C=3 RGB or C=1 "
            "luma (BT.601, cv2 RGB2GRAY); values 0..255; policy scales by 1/255",
            channels=self.channels,
            channel_order="L" if self.grayscale else "RGB",
            value_range=[0, 255],
            preprocess="centre crop to the policy aspect and hfov, then cv2.resize INTER_AREA "
            "(INTER_LINEAR when upscaling), then RGB->luma if grayscale",
            image_orientation="down-looking; image up = vehicle nose (body +x), image right = body +y",
        )
        d["telemetry"] = list(self.telemetry)
        if self.telemetry:
            d["telemetry_inputs"] = [
                {"name": t, "scale": TELEMETRY_FIELDS[t][0], "doc": TELEMETRY_FIELDS[t][1]} for t in self.telemetry
            ]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ObservationSpec:
        names = {f.name for f in fields(cls)}
        d = {**CARD_OBSERVATION_DEFAULTS, **d}
        missing = names - set(d)
        if missing:
            raise ValueError(f"observation spec lacks {sorted(missing)}")
        spec = cls(**{k: (tuple(d[k]) if k == "telemetry" and isinstance(d[k], list) else d[k]) for k in names})
        if "shape" in d and list(d["shape"]) != list(spec.shape):
            raise ValueError(f"observation spec shape {d['shape']} does not match its fields ({list(spec.shape)})")
        if d.get("layout", LAYOUT) != LAYOUT:
            raise ValueError(f"observation layout {d.get('layout')!r} is not {LAYOUT!r}")
        return spec


def _crop_box(h: int, w: int, spec: ObservationSpec, src_hfov_deg: float | None) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1): centred crop with the spec's aspect (and hfov, when the source's is known)."""
    cw, ch = float(w), float(h)
    if src_hfov_deg is not None:
        if src_hfov_deg + 1e-9 < spec.hfov_deg:
            raise ValueError(
                f"camera hfov {src_hfov_deg} deg is narrower than the policy's {spec.hfov_deg} deg; "
                "the policy image cannot be made from it"
            )
        cw = w * math.tan(math.radians(spec.hfov_deg) / 2) / math.tan(math.radians(src_hfov_deg) / 2)
        ch = cw * spec.height_px / spec.width_px
        if ch > h + 1e-6:
            raise ValueError(
                f"a {w}x{h} frame with hfov {src_hfov_deg} deg is too short for the policy's "
                f"{spec.width_px}x{spec.height_px} at hfov {spec.hfov_deg} deg"
            )
    else:
        aspect = spec.width_px / spec.height_px
        if w / h > aspect:
            cw = h * aspect
        else:
            ch = w / aspect
    cwi, chi = max(1, int(round(cw))), max(1, int(round(ch)))
    x0, y0 = (w - cwi) // 2, (h - chi) // 2
    return y0, y0 + chi, x0, x0 + cwi


def preprocess(
    frame: np.ndarray, spec: ObservationSpec, src_hfov_deg: float | None = None, bgr: bool = False
) -> np.ndarray:
    """One camera frame -> one policy frame of shape spec.frame_shape (C, H, W) uint8.

    `frame` is (H, W, 3) RGB uint8 (BGR with `bgr=True`, as cv2.VideoCapture gives) or (H, W)
    grey. Steps: centred crop to the policy's aspect ratio (and, when `src_hfov_deg` is given, to
    the policy's horizontal FOV), area resize to the policy resolution, RGB -> luma if the spec
    is grayscale, HWC -> CHW. A frame already at the policy size (the training env's case, which
    renders at the policy resolution and FOV) only has its colour/layout converted.
    """
    f = np.asarray(frame)
    if f.dtype != np.uint8:
        raise ValueError(f"frame must be uint8, got {f.dtype}")
    if f.ndim == 3 and f.shape[2] == 1:
        f = f[:, :, 0]
    if f.ndim == 2:
        if not spec.grayscale:
            raise ValueError("a grey frame cannot feed an RGB policy")
    elif not (f.ndim == 3 and f.shape[2] == 3):
        raise ValueError(f"frame must be (H, W, 3) or (H, W), got shape {f.shape}")
    h, w = f.shape[:2]
    if (h, w) != (spec.height_px, spec.width_px) or src_hfov_deg is not None:
        y0, y1, x0, x1 = _crop_box(h, w, spec, src_hfov_deg)
        f = f[y0:y1, x0:x1]
        if f.shape[:2] != (spec.height_px, spec.width_px):
            up = f.shape[1] < spec.width_px or f.shape[0] < spec.height_px
            f = cv2.resize(f, (spec.width_px, spec.height_px), interpolation=cv2.INTER_LINEAR if up else cv2.INTER_AREA)
    if f.ndim == 3:
        if spec.grayscale:
            f = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY if bgr else cv2.COLOR_RGB2GRAY)
        elif bgr:
            f = f[:, :, ::-1]
    if f.ndim == 2:
        out = f[None]
        return out.copy() if np.shares_memory(out, frame) else out
    return np.ascontiguousarray(f.transpose(2, 0, 1))


class FrameStacker:
    """Keeps the last `spec.frame_stack` policy frames; `push` one camera frame per decision.

    >>> st = FrameStacker(spec); st.reset()
    >>> obs = st.push(rgb)          # first push after reset fills every slot with this frame
    >>> obs = st.push(next_rgb)     # (frame_stack*C, H, W), oldest first, a fresh array each call

    A spec that `needs_state` (a held frame, history fields) is pushed with `push_state(frame, vel_ned_mps,
    yaw_rad, pos_ned_m)`, which also builds the telemetry vector; `oldest_push` is then the push index
    (0 = the first after reset) of the frame in the oldest slot. With `spec.frame_interval` = m the ring keeps
    the last (frame_stack - 1) m + 1 pushes and the stack takes every m-th, newest included.
    """

    def __init__(self, spec: ObservationSpec, src_hfov_deg: float | None = None, bgr: bool = False) -> None:
        self.spec = spec
        self.src_hfov_deg = src_hfov_deg
        self.bgr = bgr
        self._c = spec.channels
        self._size = (spec.frame_stack - 1) * spec.frame_interval + 1  # pushes the ring keeps
        self._ring = np.zeros((self._size,) + spec.frame_shape, np.uint8)
        self._pos = np.zeros((self._size, 3))  # the vehicle's local NED position at each ring frame
        self._held: tuple[np.ndarray, np.ndarray, int] | None = None  # newest frame at or above hold_below_m
        self._head = -1  # slot of the newest frame; -1 = empty
        self.frames_pushed = 0

    def reset(self) -> None:
        self._head = -1
        self._held = None
        self.frames_pushed = 0

    def push(self, frame: np.ndarray, telemetry: np.ndarray | None = None) -> Any:
        """Preprocess `frame`, append it, return the observation: the stacked frames, or with a
        telemetry spec `{"frames": stack, "telemetry": telemetry}` (`telemetry` from `telemetry_vector`)."""
        return self.push_preprocessed(preprocess(frame, self.spec, self.src_hfov_deg, self.bgr), telemetry)

    def push_state(self, frame: np.ndarray, vel_ned_mps: Any, yaw_rad: float, pos_ned_m: Any,
                   pad_estimate: tuple[float, float, float] | None = None) -> Any:
        """`push` for any spec with telemetry: the telemetry vector from the vehicle's state at this frame
        (`telemetry_vector`; `pad_estimate`: for PAD_FIELDS), the held frame and the history
        fields from the positions of earlier pushes."""
        pos = np.asarray(pos_ned_m, dtype=float).reshape(3)
        vel = np.asarray(vel_ned_mps, dtype=float).reshape(3)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and math.isfinite(float(yaw_rad))):
            # refused before the frame is stacked: a decision that is not made leaves the stack as it was
            raise ValueError(f"telemetry not finite: pos_ned_m={tuple(pos)}, vel_ned_mps={tuple(vel)}, yaw_rad={yaw_rad}")
        self._append(preprocess(frame, self.spec, self.src_hfov_deg, self.bgr), pos)
        moved = None
        if HISTORY_FIELDS.intersection(self.spec.telemetry):
            d = pos - self._oldest()[1]
            moved = (float(d[0]), float(d[1]))
        tel = telemetry_vector(self.spec.telemetry, vel, yaw_rad, float(pos[2]), moved, pad_estimate)
        return {FRAMES_KEY: self.observation(), TELEMETRY_KEY: tel} if self.spec.telemetry else self.observation()

    def push_preprocessed(self, pf: np.ndarray, telemetry: np.ndarray | None = None) -> Any:
        """Append a frame already in policy format (C, H, W) uint8 (telemetry as in `push`)."""
        if self.spec.needs_state:
            raise ValueError("this observation spec holds a frame or takes history fields: push with push_state "
                             "(the vehicle's state at each frame)")
        n = len(self.spec.telemetry)
        if n:
            tel = np.asarray(telemetry if telemetry is not None else (), dtype=np.float32)
            if tel.shape != (n,) or not np.all(np.isfinite(tel)):
                raise ValueError(f"this observation needs {n} finite telemetry values {self.spec.telemetry}, got {telemetry!r}")
        elif telemetry is not None:
            raise ValueError("telemetry given, but this observation spec takes none")
        self._append(pf, None)
        if n:
            return {FRAMES_KEY: self.observation(), TELEMETRY_KEY: tel.copy()}
        return self.observation()

    def _append(self, pf: np.ndarray, pos: np.ndarray | None) -> None:
        if pf.shape != self.spec.frame_shape:
            raise ValueError(f"frame shape {pf.shape} != {self.spec.frame_shape}")
        k = self._size
        if self._head < 0:
            self._ring[:] = pf
            self._pos[:] = 0.0 if pos is None else pos
            self._head = 0
        else:
            self._head = (self._head + 1) % k
            self._ring[self._head] = pf
            if pos is not None:
                self._pos[self._head] = pos
        if self.spec.hold_below_m > 0 and pos is not None and -pos[2] >= self.spec.hold_below_m:
            self._held = (self._ring[self._head].copy(), pos.copy(), self.frames_pushed)
        self.frames_pushed += 1

    def _oldest(self) -> tuple[np.ndarray, np.ndarray, int]:
        """(frame, position, push index) of the oldest slot: the ring's oldest, or the held frame once the ring
        has moved past it."""
        k = self._size
        ring_idx = max(0, self.frames_pushed - k)
        if self._held is not None and self._held[2] < ring_idx:
            return self._held
        j = (self._head + 1) % k
        return self._ring[j], self._pos[j], ring_idx

    @property
    def oldest_push(self) -> int:
        if self._head < 0:
            raise RuntimeError("FrameStacker is empty; push a frame first")
        return self._oldest()[2]

    def observation(self) -> np.ndarray:
        if self._head < 0:
            raise RuntimeError("FrameStacker is empty; push a frame first")
        k, c, m = self.spec.frame_stack, self._c, self.spec.frame_interval
        out = np.empty(self.spec.shape, np.uint8)
        for j in range(k):  # j = 0 oldest
            out[j * c : (j + 1) * c] = self._ring[(self._head + 1 + j * m) % self._size]
        if self.spec.hold_below_m > 0:
            out[:c] = self._oldest()[0]
        return out
