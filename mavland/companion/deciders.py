"""What decides the setpoint: a policy card or a classical controller, behind one small interface.

    d = PolicyDecider(policy, stacker)  or  ControllerDecider(controller, ground_truth, telemetry, bgr)
    d.reset()
    dec = d.decide(frame, t_s)    # frame: the newest camera frame, None when none is fresh this tick

A `Decision` carries the body-velocity setpoint (None: no opinion this tick, keep the last one),
the action index (-1: none), the Q-values (policy only), the controller's mode and target estimate,
and whether the marker was visible. Both deciders are the only place where the stack -> Q-values
-> argmax path (policy) or the frame -> detector -> PBVS path (controller) runs in the companion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from mavland import actions as A
from mavland.observation import TELEMETRY_KEY
from mavsim.geometry import quat_yaw

__all__ = ["Decision", "Decider", "PolicyDecider", "ControllerDecider", "TELEMETRY_SOURCES"]


@dataclass
class Decision:
    setpoint: tuple[float, ...] | None  # body frame (forward, right, down) m/s [, yaw rate deg/s]; None: keep the last
    action: int = -1  # the card's action index (-1: none)
    q_values: np.ndarray | None = None
    mode: str | None = None  # a controller's mode (acquire | track | final | hold | climb | abort)
    mode_changed_from: str | None = None
    target_ned: np.ndarray | None = None
    target_yaw_rad: float | None = None  # a controller's estimate of the pad's heading (NED)
    marker_visible: bool = True  # as far as this decider can tell (feeds the marker-lost failsafe)
    abort: bool = False  # the decider itself gave up (a controller's ABORT mode)
    telemetry: dict[str, float] | None = None  # the telemetry inputs the policy was fed (cards with telemetry)


class Decider:
    """Interface: altitudes and rate to fly by, `reset`, `decide`, `stats`."""

    name: str
    start_altitude_m: float
    land_altitude_m: float
    decision_rate_hz: float
    quantised: bool = True  # emits action indices (a continuous controller does not)
    owns_marker_loss: bool = False  # handles marker loss itself: the app's marker-lost rule is off
    tel: Any = None  # the vehicle's telemetry (mavland.companion.vehicle.Telemetry); the app sets it at connect

    def reset(self) -> None:
        raise NotImplementedError

    def decide(self, frame: Any | None, t_s: float) -> Decision:
        raise NotImplementedError

    def reset_stack(self, frame: Any | None) -> Decision | None:
        """After a re-acquisition: forget the history; a fresh decision from `frame` if there is one."""
        return None

    def stats(self) -> dict | None:
        return None


TELEMETRY_SOURCES = ("auto", "mavsdk")


class PolicyDecider(Decider):
    """A policy card: frame [+ vehicle telemetry] -> `FrameStacker` -> onnxruntime Q-values -> greedy action.

    A card with telemetry inputs (`policy.telemetry_fields`) gets them at each decision through
    `mavland.observation.telemetry_vector`, the conversion the training env uses, from
    `telemetry_source`:
      "mavsdk"  the vehicle's MAVSDK telemetry (`position_velocity_ned`, `attitude_quaternion`), always;
      "auto"    the true state the sim camera rendered the frame from (a perfect EKF, as in-process and
                as the classical controllers' pose in sim: lockstep flights then repeat exactly, since
                MAVSDK's messages carry no sim time to pair with a frame), and MAVSDK for any other camera.
    A card with the pad estimate's inputs (`pad_vel_*`) also gets `pad`, a `mavland.pad_estimate.PadEstimator`
    (with `pad_src`: the frames' FOV, None = its own camera's, and whether they are BGR), fed every decision's frame
    and the same pose. Telemetry not yet received (NaN) raises ValueError, like a non-finite Q-value."""

    def __init__(self, policy: Any, stacker: Any, telemetry: Any | None = None, telemetry_source: str = "auto",
                 pad: Any | None = None, pad_src: tuple[float | None, bool] = (None, False)) -> None:
        if telemetry_source not in TELEMETRY_SOURCES:
            raise ValueError(f"telemetry source {telemetry_source!r}: use {' or '.join(TELEMETRY_SOURCES)}")
        self.policy, self.stacker, self.tel, self.telemetry_source = policy, stacker, telemetry, telemetry_source
        self.telemetry_fields: tuple[str, ...] = tuple(getattr(policy, "telemetry_fields", ()) or ())
        if self.telemetry_fields and telemetry is None:
            raise ValueError(f"the policy takes autopilot telemetry {list(self.telemetry_fields)}; none is available "
                             "(an offline replay has no vehicle): give the flight's own .tlog with --telemetry "
                             "FLIGHT.tlog, or replay with a camera-only card such as policies/ddqn_camera_only.json")
        self.name = "policy"
        self.start_altitude_m = policy.start_altitude_m
        self.land_altitude_m = policy.land_altitude_m
        self.low_altitude_m = policy.low_altitude_m
        self.decision_rate_hz = policy.decision_rate_hz
        self.actions = getattr(policy, "action_table", A.PAPER_TABLE)  # the card's table (mavland.actions)
        self.telemetry_from: dict[str, int] = {}  # decisions fed from each source ("truth", "mavsdk")
        self.pad, self.pad_src = pad, pad_src
        if stacker.spec.needs_pad_estimate and pad is None:
            raise ValueError("the policy takes the camera's pad estimate (pad_vel_* inputs); no estimator was given")

    def reset(self) -> None:
        self.stacker.reset()
        if self.pad is not None:
            self.pad.reset()

    def _state_now(self, frame: Any | None = None) -> Any:
        """The vehicle state a decision on `frame` reads its telemetry inputs from (see the class doc)."""
        truth = getattr(frame, "truth", None) if self.telemetry_source == "auto" else None
        src, t = ("truth", truth) if truth is not None else ("mavsdk", self.tel)
        self.telemetry_from[src] = self.telemetry_from.get(src, 0) + 1
        return t

    def _act(self, image: np.ndarray, visible: bool, frame: Any | None = None) -> Decision:
        if self.telemetry_fields:  # the one push for any card with telemetry (held frame, history fields too)
            t = self._state_now(frame)
            pad = None if self.pad is None else self.pad.update_from_camera(
                image, self.pad_src[0], self.pad_src[1], float(frame.t_s), t.pos_ned_m, t.quat_wxyz)  # type: ignore[union-attr]
            obs = self.stacker.push_state(image, t.vel_ned_mps, quat_yaw(t.quat_wxyz), t.pos_ned_m, pad)
            tel = obs[TELEMETRY_KEY]
        else:
            obs, tel = self.stacker.push(image), None
        q = self.policy.q_values(obs)
        if not np.all(np.isfinite(q)):
            raise ValueError("non-finite Q-values")
        act = int(np.argmax(q))
        fed = None if tel is None else {k: float(v) for k, v in zip(self.telemetry_fields, tel)}
        vx, vy, vz, yaw_rate_dps = self.actions.command(act)
        sp = (vx, vy, vz) if yaw_rate_dps == 0.0 else (vx, vy, vz, yaw_rate_dps)
        return Decision(sp, act, q, marker_visible=visible, telemetry=fed)

    def decide(self, frame: Any | None, t_s: float) -> Decision:
        if frame is None:
            return Decision(None)
        visible = True if frame.marker_visible is None else bool(frame.marker_visible)
        return self._act(frame.image, visible, frame)

    def reset_stack(self, frame: Any | None) -> Decision | None:
        self.stacker.reset()
        return None if frame is None else self._act(frame.image, True, frame)

    def stats(self) -> dict | None:
        return {"telemetry_from": dict(self.telemetry_from)} if self.telemetry_fields else None


class ControllerDecider(Decider):
    """A classical controller (`mavland.companion.controllers`): frame + vehicle pose -> body velocity.

    The pose: in sim the true pose the frame was rendered from (a perfect EKF, as in-process), else
    the autopilot's telemetry (PX4's landing_target_estimator also combines the camera with the
    autopilot's attitude and position)."""

    owns_marker_loss = True

    def __init__(self, controller: Any, ground_truth: Any | None, telemetry: Any, bgr: bool) -> None:
        self.ctrl, self.gt, self.tel, self.bgr = controller, ground_truth, telemetry, bool(bgr)
        self.name = controller.name
        self.quantised = bool(controller.quantised)
        self.start_altitude_m = controller.start_altitude_m
        self.land_altitude_m = controller.land_altitude_m
        self.decision_rate_hz = controller.decision_rate_hz
        self.modes: dict[str, int] = {}

    def reset(self) -> None:
        self.ctrl.reset()

    def _pose(self, frame: Any | None, t_s: float) -> tuple[Any, Any, Any]:
        truth = getattr(frame, "truth", None) if frame is not None else None
        if truth is None and self.gt is not None:
            truth = self.gt.pose_at(t_s) or self.gt.latest
        if truth is not None:
            return truth.pos_ned_m, truth.quat_wxyz, truth.vel_ned_mps
        t = self.tel
        if not (np.all(np.isfinite(t.pos_ned_m)) and np.all(np.isfinite(t.quat_wxyz))):
            raise ValueError("no vehicle position/attitude telemetry yet")
        return t.pos_ned_m, t.quat_wxyz, t.vel_ned_mps

    def decide(self, frame: Any | None, t_s: float) -> Decision:
        pos, quat, vel = self._pose(frame, t_s)
        img = None
        if frame is not None:
            img = frame.image
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if self.bgr else cv2.COLOR_RGB2GRAY)
        prev = self.ctrl.mode
        d = self.ctrl.decide(img, t_s, pos, quat, vel)
        self.modes[d.mode] = self.modes.get(d.mode, 0) + 1
        # marker_visible: detected in this frame (the app's marker-lost rule stays off for a controller;
        # the precland streamer sends a LANDING_TARGET only for a detection)
        return Decision(d.setpoint, d.action, None, d.mode, prev if d.mode != prev else None, d.target_ned,
                        d.target_yaw_rad, marker_visible=d.detected, abort=d.abort)

    def stats(self) -> dict:
        return self.ctrl.stats()
