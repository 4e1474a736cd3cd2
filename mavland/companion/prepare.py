"""The PREPARE state: the world, the decider (a policy card or a controller) and the frame source.

Nothing here touches the vehicle: any problem is a `PolicyCardError` (the flight is REFUSED, exit 3,
nothing connected, never armed). The world is the TOML the SITL got; a card is validated against
the camera and the action set (`card_check.validate_card`); with `--camera sim` the SITL's ground
truth (its clock, and the pose the sim camera renders from) is opened and, if asked, lockstep.
`sim_checks` is the other half of "the right world", run by HEALTH once the vehicle is connected:
the ground-truth link is live, the SITL's world fingerprint is this world's, lockstep if required.
"""

from __future__ import annotations

import logging

import numpy as np

from mavkit.errors import ExitCode
from mavland.companion.card_check import validate_card
from mavland.companion.deciders import ControllerDecider, PolicyDecider
from mavland.companion.frame_sources import FrameSource, open_frame_source
from mavland.companion.interface import FlightView
from mavland.companion.lockstep import LockstepClient
from mavland.companion.states import FlightError, FlightState, S
from mavland.observation import FrameStacker
from mavland.policy_runtime import PolicyCardError, load_policy
from mavproto.ports import instance_for_url, px4_ports

log = logging.getLogger(__name__)

__all__ = ["prepare_tick", "sim_checks"]


def _gt_port_for(connect: str) -> int:
    return px4_ports(instance_for_url(connect) or 0).gt_remote


async def prepare_tick(f: FlightView) -> tuple[FlightState, str]:
    """PREPARE in one tick (local work only: files, the card, the camera)."""
    from mavsim.config import load_world_config

    o = f.o
    if (o.policy is None) == (o.controller is None):
        raise PolicyCardError("give exactly one of --policy CARD or --controller NAME")
    f.world = load_world_config(o.world)
    f.marker_ne = (float(f.world.marker.centre_ne_m[0]), float(f.world.marker.centre_ne_m[1]))
    if o.controller is not None:
        _prepare_controller(f)
    else:
        _prepare_policy(f)
    gt = f.clock.gt
    if gt is not None:
        try:
            await gt.start()
        except OSError as exc:
            raise PolicyCardError(f"ground-truth port udp {gt.port} cannot be bound ({exc.strerror}): another "
                                  "`mavland fly` on this SITL instance? (--gt-port to choose another)") from None
        if o.lockstep != "off":
            f.clock.ls = LockstepClient(gt)
            if o.lockstep == "on":
                gt.on_lockstep = None
                f.join_lockstep()
            else:
                gt.on_lockstep = f.join_lockstep
    log.info("lockstep: %s", {"auto": "auto (joins if the SITL runs in lockstep)", "on": "on (required)",
                              "off": "off (real time)"}[o.lockstep] if gt is not None else "off (no sim camera)")
    return S.CONNECT, "world, decider and camera ready"


def _ground_truth(f: FlightView):
    from mavland.companion.ground_truth import GroundTruthFeed

    f.clock.gt = GroundTruthFeed(f.world.home, port=f.o.gt_port or _gt_port_for(f.o.connect))
    return f.clock.gt


def _open_video(f: FlightView, rate_hz: float) -> None:
    """The --save-video recorder: the frames this flight decides on, at the decision rate."""
    if f.o.save_video:
        from mavland.companion.video import VideoRecorder

        hfov = getattr(f.src, "hfov_deg", None) or (f.world.camera.effective_hfov_deg if f.o.camera == "sim" else None)
        f.video = VideoRecorder(f.o.save_video, rate_hz, hfov, f.o.camera)


def _prepare_policy(f: FlightView) -> None:
    o = f.o
    pol = load_policy(o.policy, o.threads)
    cam, gt, pad = None, None, None
    if pol.obs_spec.needs_pad_estimate:  # the card's pad_vel_* inputs: the camera's estimate, as in training
        from mavland.pad_estimate import PadEstimator

        pad = PadEstimator(f.world.marker, f.world.camera, flow=pol.obs_spec.pad_flow)
    if o.camera == "sim":
        gt = _ground_truth(f)
        cam = f.world.camera if pad is None else pad.camera  # one render at the estimator's pixels, as in training
    hfov = o.hfov_deg
    if o.offline:  # a video saved by --save-video says its frames' FOV and times (mavland.companion.video)
        from mavland.companion.video import read_sidecar

        try:
            frames = read_sidecar(o.camera)
        except ValueError as exc:
            raise PolicyCardError(str(exc)) from None
        if frames is not None:
            f.replay_frames_t_s, f.replay_fps = frames["frames_t_s"], float(frames["fps"])
            if hfov is None and o.calibration is None:
                hfov = frames.get("hfov_deg")
    f.src = _open_source(o.camera, world=f.world, ground_truth=gt, calibration=o.calibration,
                         faults=o.faults, hfov_deg=hfov, effects=_camera_effects(f), camera=cam if pad else None)
    validate_card(pol, source_hfov_deg=f.src.hfov_deg, sim_camera=cam,
                  world_control_rate_hz=f.world.control_rate_hz if o.camera == "sim" else None,
                  app_rate_hz=pol.decision_rate_hz)
    size = getattr(f.src, "frame_size", None)
    if size:  # an OpenCV source: the policy image must be cut from its frames (FOV and aspect)
        from mavland.observation import preprocess

        try:
            preprocess(np.zeros((size[1], size[0], 3), np.uint8), pol.obs_spec, f.src.hfov_deg, f.src.bgr)
        except ValueError as exc:
            raise PolicyCardError(f"camera {o.camera} ({size[0]}x{size[1]}) cannot feed the policy: {exc}") from None
    stacker = FrameStacker(pol.obs_spec, src_hfov_deg=None if o.camera == "sim" else f.src.hfov_deg, bgr=f.src.bgr)
    tel = f.tel
    if o.offline:
        tel = None
        if o.telemetry:  # the flight's own .tlog feeds the card's telemetry inputs, frame by frame
            from mavland.companion.tlog import TlogTelemetry
            from mavland.companion.vehicle import Telemetry

            try:
                f.replay_tel = TlogTelemetry(o.telemetry)
            except (OSError, ValueError) as exc:
                raise PolicyCardError(str(exc)) from None
            tel = Telemetry()
    try:
        f.decider = PolicyDecider(pol, stacker, tel, o.policy_telemetry, pad=pad,
                                  pad_src=(None if o.camera == "sim" else f.src.hfov_deg, bool(f.src.bgr)))
    except ValueError as exc:
        raise PolicyCardError(f"{pol.card_path}: {exc}") from None
    _open_video(f, pol.decision_rate_hz)
    log.info("policy %s: obs %s at %.0f Hz, start %.2f m, hand-over below %.2f m; camera %s (hfov %.1f deg)",
             pol.card_path.name, pol.obs_spec.shape, pol.decision_rate_hz, pol.start_altitude_m,
             pol.land_altitude_m, o.camera, f.src.hfov_deg or float("nan"))
    if cam is not None:
        f.flog.static_world(f.world.marker, cam)


def _prepare_controller(f: FlightView) -> None:
    from mavland.companion.controllers import camera_for_source, load_controller

    o = f.o
    if o.offline:
        raise PolicyCardError("--offline replays a video through a policy; a controller needs the vehicle's pose")
    ctrl = load_controller(o.controller, f.world, takeoff_alt_m=o.takeoff_alt_m)
    gt = None
    if o.camera == "sim":
        gt = _ground_truth(f)
        f.src = _open_source("sim", world=f.world, ground_truth=gt, faults=o.faults,
                             camera=ctrl.camera, gray=True, effects=_camera_effects(f))
    else:
        f.src = _open_source(o.camera, world=f.world, calibration=o.calibration, faults=o.faults,
                             hfov_deg=o.hfov_deg)
        size = getattr(f.src, "frame_size", None)
        if not size:
            raise PolicyCardError(f"camera {o.camera}: frame size unknown; a controller needs it for its intrinsics")
        ctrl = load_controller(o.controller, f.world, takeoff_alt_m=o.takeoff_alt_m,
                               camera=camera_for_source(f.world, size, f.src.K, f.src.hfov_deg))
    f.decider = ControllerDecider(ctrl, gt, f.tel, f.src.bgr)
    _open_video(f, ctrl.decision_rate_hz)
    log.info("controller %s: %dx%d detector camera (hfov %.1f deg) at %.0f Hz, take-off %.2f m, hand-over below "
             "%.2f m; camera %s", ctrl.name, ctrl.camera.width_px, ctrl.camera.height_px, ctrl.camera.hfov_deg,
             ctrl.decision_rate_hz, ctrl.start_altitude_m, ctrl.land_altitude_m, o.camera)
    f.flog.static_world(f.world.marker, ctrl.camera)


def _camera_effects(f: FlightView):
    """The world file's `[camera_effects]` (sim camera only): (ImageEffectsConfig, seed) or None."""
    if f.o.camera != "sim":
        return None
    from mavsim.config import load_camera_effects

    eff = load_camera_effects(f.o.world)
    if eff is not None:
        log.info("sim camera: image effects %s (seed %s)", eff[0], eff[1])
    return eff


def _open_source(spec: str, **kw) -> FrameSource:
    try:
        return open_frame_source(spec, **kw)
    except ValueError as exc:  # a camera that does not open, a bad calibration file
        raise PolicyCardError(str(exc)) from None


async def sim_checks(f: FlightView) -> None:
    """HEALTH's command with --camera sim: the ground-truth link is there, the SITL flies our world, lockstep if required."""
    from mavproto.fingerprint import FINGERPRINT_PARAM, world_fingerprint

    if await f.gt.wait_until(-1e9, 5.0) is None:
        raise FlightError(f"no ground truth (HIL_STATE_QUATERNION) on udp port {f.gt.port}: the sim camera "
                          "needs the SITL's ground-truth link", ExitCode.REFUSED)
    ours = world_fingerprint(f.world)
    theirs = await f.vehicle.get_param_int(FINGERPRINT_PARAM)
    if theirs is None:
        raise FlightError(f"the autopilot has no {FINGERPRINT_PARAM} parameter: --camera sim needs the mavland SITL "
                          "(a real vehicle flies with a real camera)", ExitCode.REFUSED)
    if theirs != ours:
        raise FlightError(f"world mismatch: the SITL's world fingerprint {theirs} != this companion's {ours} "
                          f"({f.o.world or 'the built-in world'}): start both with the same world file "
                          "(python -m sitl --config F / mavland fly --world F)", ExitCode.REFUSED)
    if f.o.lockstep == "on" and f.gt.lockstep_hold_s is None:
        raise FlightError("--lockstep on, but the SITL does not run in lockstep (no hold notice on the ground-truth "
                          "link): start it with --lockstep", ExitCode.REFUSED)
