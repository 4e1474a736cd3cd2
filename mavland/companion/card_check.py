"""Validate a loaded policy card against this flight's camera, actions and rates.

The card itself is read by the one loader, `mavland.policy_runtime.load_policy` (torch-free; a
corrupt card or ONNX file raises its `PolicyCardError`). This module runs BEFORE arming: any
mismatch raises `PolicyCardError` with every problem listed, and the app never arms.

Checked (card value vs what this flight will feed / send):
  * frame stack, channels, resolution: the card's observation spec is internally consistent and is
    what `mavland.observation.FrameStacker` will build;
  * action table: the card's (vx, vy) table, descent rate and hover index equal `mavland.actions`
    (what the companion sends for an index);
  * control rate: card decision rate == the world's `control_rate_hz` (sim) and == the rate the
    app will run at;
  * camera FOV: the source FOV is known and not narrower than the policy's (a wider one is cropped
    by `preprocess`); for the sim camera it must equal it, and the mount must be the card's.
"""

from __future__ import annotations

import math

import numpy as np

from mavland import actions as A
from mavland.policy_runtime import OnnxPolicy, PolicyCardError

__all__ = ["validate_card"]


def validate_card(pol: OnnxPolicy, *, source_hfov_deg: float | None, sim_camera=None,
                  world_control_rate_hz: float | None = None, app_rate_hz: float | None = None,
                  speed_mps: float = A.SPEED_MPS, descent_mps: float = A.DESCENT_MPS) -> list[str]:
    """Every way the card disagrees with this flight's camera and actions; raises if any."""
    problems: list[str] = []
    spec, acts = pol.obs_spec, pol.actions
    # (the ONNX input shape vs the card's observation is checked by the loader, `OnnxPolicy`)
    # action table
    name = acts.get("name", "paper")
    if name != "paper":  # another shipped table (the moving card's): the companion sends what the card's table says
        try:
            got = A.table_from_spec(acts)
        except ValueError as exc:
            problems.append(f"action table: {exc}")
        else:
            want_t = A.table_named(name, descent_mps=descent_mps) if name in A.ACTION_TABLES else None
            if want_t is None or got != want_t:
                problems.append(f"action table {name!r}: card {got} is not the shipped table {want_t}")
    else:
        want = A.action_table_spec(speed_mps, descent_mps, spec.decision_rate_hz)
        if int(acts.get("n", -1)) != want["n"]:
            problems.append(f"action table: card has {acts.get('n')} actions, the companion sends {want['n']}")
        table = acts.get("vx_vy_mps")
        if table is None or np.shape(table) != (want["n"], 2) or not np.allclose(table, want["vx_vy_mps"], atol=1e-6):
            problems.append(f"action table: card (vx, vy) {table} != companion's {want['vx_vy_mps']}")
        vz = acts.get("vz_down_mps")
        if vz is None or not math.isclose(float(vz), descent_mps, abs_tol=1e-6):
            problems.append(f"descent rate: card {vz} m/s != companion's {descent_mps} m/s")
        if int(acts.get("hover_action", A.HOVER_ACTION)) != A.HOVER_ACTION:
            problems.append(f"hover action: card {acts.get('hover_action')} != {A.HOVER_ACTION}")
    for key, want_v in (("descent_mps", descent_mps), ("control_rate_hz", spec.decision_rate_hz), ("frame_stack", spec.frame_stack)):
        v = pol.card.get(key)
        if v is not None and not math.isclose(float(v), float(want_v), abs_tol=1e-6):
            problems.append(f"{key}: card top level says {v}, expected {want_v}")
    # control rate
    rate_a = acts.get("decision_rate_hz")
    if rate_a is not None and not math.isclose(float(rate_a), spec.decision_rate_hz):
        problems.append(f"control rate: card actions say {rate_a} Hz, its observation {spec.decision_rate_hz} Hz")
    for what, r in (("world control_rate_hz", world_control_rate_hz), ("companion loop", app_rate_hz)):
        if r is not None and not math.isclose(float(r), spec.decision_rate_hz):
            problems.append(f"control rate: policy trained at {spec.decision_rate_hz} Hz, {what} is {r} Hz")
    # camera FOV
    if source_hfov_deg is None:
        problems.append("camera FOV unknown: pass --calibration (or --hfov) so frames can be cropped to the policy's "
                        f"{spec.hfov_deg:.1f} deg")
    elif source_hfov_deg + 0.05 < spec.hfov_deg:
        problems.append(f"camera FOV: source {source_hfov_deg:.2f} deg is narrower than the policy's {spec.hfov_deg:.2f} deg")
    if sim_camera is not None:
        if getattr(sim_camera, "has_distortion", False):
            problems.append("camera: the world's [camera] has distortion; `--camera sim` renders the policy's own "
                            "pinhole camera (a calibrated camera is flown in-process: `mavland eval --calibration`)")
        if source_hfov_deg is not None and abs(source_hfov_deg - spec.hfov_deg) > 0.05:
            problems.append(f"camera FOV: sim camera {source_hfov_deg:.2f} deg != policy's {spec.hfov_deg:.2f} deg")
        mount = pol.camera.get("mount_rpy_deg")
        if mount is not None and not np.allclose(mount, sim_camera.mount_rpy_deg, atol=1e-6):
            problems.append(f"camera mount: card rpy {mount} deg != world camera {list(sim_camera.mount_rpy_deg)} deg")
        ar_c = sim_camera.width_px / sim_camera.height_px
        if abs(ar_c - spec.width_px / spec.height_px) > 1e-6:
            problems.append(f"camera aspect {sim_camera.width_px}x{sim_camera.height_px} != policy {spec.width_px}x{spec.height_px}")
    if problems:
        raise PolicyCardError(f"policy card {pol.card_path} does not match this flight:\n  - " + "\n  - ".join(problems))
    return problems
