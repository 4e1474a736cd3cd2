"""A hand-written, torch-free ONNX "policy" in the policy-card format: dark-blob centroid servoing.

Not learned. It exists so the companion pipeline (card check, onnxruntime, frame stack,
MAVLink, failsafes, rerun) can be tested end to end before / without a trained policy, and as a
classical baseline. From the newest frame of the stack it computes the weighted centroid of dark
pixels (the black marker on its white pad), and scores each of the 9 actions by how well its
(vx, vy) direction matches the direction to the centroid:

    w = relu(T - luma)^2,  (u, v) = sum(w * grid) / (sum(w) + eps)   (in [-1, 1], image centre 0)
    target = clip(gain * s * (-v, u), -1, 1)   (image up = nose = +vx, image right = +vy)
    s = clip(1 - sum(w) / (stop_fraction * H * W * T^2), 0, 1): steering fades out as the marker fills
    the image (below ~0.6 m its asymmetric bit pattern would bias the centroid), leaving the descent
    Q_a = -(|dx_a - target_x| + |dy_a - target_y|),  dx_a, dy_a in {-1, 0, 1}

Input uint8 (N, K*C, H, W) like a trained policy's; output float32 (N, 9).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mavland import actions as A
from mavland.observation import ObservationSpec

__all__ = ["build_centroid_policy"]


def _graph(spec: ObservationSpec, threshold: float, gain: float, stop_fraction: float):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    kc, h, w = spec.shape
    c = spec.channels
    xs = ((np.arange(w) - (w - 1) / 2) / (w / 2)).astype(np.float32)
    ys = ((np.arange(h) - (h - 1) / 2) / (h / 2)).astype(np.float32)
    gx = np.broadcast_to(xs[None, None, None, :], (1, 1, h, w)).copy()
    gy = np.broadcast_to(ys[None, None, :, None], (1, 1, h, w)).copy()
    table = np.array([[np.sign(vx), np.sign(vy)] for vx, vy in A.action_table()], np.float32)  # (9, 2)
    luma_w = np.array([0.299, 0.587, 0.114] if c == 3 else [1.0], np.float32).reshape(1, c, 1, 1)
    inits = [
        numpy_helper.from_array(np.array([kc - c], np.int64), "s0"),
        numpy_helper.from_array(np.array([kc], np.int64), "s1"),
        numpy_helper.from_array(np.array([1], np.int64), "ax1"),
        numpy_helper.from_array(luma_w, "lw"),
        numpy_helper.from_array(np.array(threshold, np.float32), "thr"),
        numpy_helper.from_array(gx, "gx"),
        numpy_helper.from_array(gy, "gy"),
        numpy_helper.from_array(np.array(1e-3, np.float32), "eps"),
        numpy_helper.from_array(np.array(gain, np.float32), "gain"),
        numpy_helper.from_array(np.array(-gain, np.float32), "ngain"),
        numpy_helper.from_array(np.array(-1.0, np.float32), "m1"),
        numpy_helper.from_array(np.array(1.0, np.float32), "p1"),
        numpy_helper.from_array(np.array(0.0, np.float32), "z0"),
        numpy_helper.from_array(np.array(stop_fraction * h * w * threshold**2, np.float32), "wfull"),
        numpy_helper.from_array(np.array([1, 2, 3], np.int64), "ax123"),
        numpy_helper.from_array(table[:, 0][None], "tx"),
        numpy_helper.from_array(table[:, 1][None], "ty"),
    ]
    n = helper.make_node
    nodes = [
        n("Slice", ["obs", "s0", "s1", "ax1"], ["last"]),
        n("Cast", ["last"], ["lastf"], to=TensorProto.FLOAT),
        n("Mul", ["lastf", "lw"], ["lw_"]),
        n("ReduceSum", ["lw_", "ax1"], ["luma"], keepdims=1),
        n("Sub", ["thr", "luma"], ["d"]),
        n("Relu", ["d"], ["dr"]),
        n("Mul", ["dr", "dr"], ["wt"]),
        n("ReduceSum", ["wt", "ax123"], ["W"], keepdims=0),
        n("Add", ["W", "eps"], ["We"]),
        n("Mul", ["wt", "gx"], ["wx"]),
        n("Mul", ["wt", "gy"], ["wy"]),
        n("ReduceSum", ["wx", "ax123"], ["Sx"], keepdims=0),
        n("ReduceSum", ["wy", "ax123"], ["Sy"], keepdims=0),
        n("Div", ["Sx", "We"], ["u"]),
        n("Div", ["Sy", "We"], ["v"]),
        n("Div", ["W", "wfull"], ["frac"]),
        n("Sub", ["p1", "frac"], ["sc0"]),
        n("Clip", ["sc0", "z0", "p1"], ["sc"]),
        n("Mul", ["v", "ngain"], ["tvx0"]),
        n("Mul", ["u", "gain"], ["tvy0"]),
        n("Mul", ["tvx0", "sc"], ["tvx"]),
        n("Mul", ["tvy0", "sc"], ["tvy"]),
        n("Clip", ["tvx", "m1", "p1"], ["cx"]),
        n("Clip", ["tvy", "m1", "p1"], ["cy"]),
        n("Unsqueeze", ["cx", "ax1"], ["cx1"]),
        n("Unsqueeze", ["cy", "ax1"], ["cy1"]),
        n("Sub", ["tx", "cx1"], ["ex"]),
        n("Sub", ["ty", "cy1"], ["ey"]),
        n("Abs", ["ex"], ["aex"]),
        n("Abs", ["ey"], ["aey"]),
        n("Add", ["aex", "aey"], ["err"]),
        n("Neg", ["err"], ["q"]),
    ]
    g = helper.make_graph(
        nodes, "centroid_policy",
        [helper.make_tensor_value_info("obs", TensorProto.UINT8, [None, kc, h, w])],
        [helper.make_tensor_value_info("q", TensorProto.FLOAT, [None, A.N_ACTIONS])],
        inits,
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], producer_name="mavland.companion.centroid_policy")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def build_centroid_policy(out: str | Path, spec: ObservationSpec | None = None, *, threshold: float = 60.0,
                          gain: float = 5.0, stop_fraction: float = 0.25, world=None, task: dict | None = None) -> Path:  # noqa: ANN001
    """Write `<out>.onnx` + `<out>.json` (a mavland-policy-card); returns the card path."""
    from mavland.policy_runtime import CARD_FORMAT, CARD_VERSION, sha256_file

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if spec is None:
        spec = ObservationSpec()
    if world is None:
        from sitl.world import WorldConfig

        world = WorldConfig()
    cam = world.camera
    onnx_path = out.with_suffix(".onnx")
    onnx_path.write_bytes(_graph(spec, threshold, gain, stop_fraction).SerializeToString())
    obs = spec.to_dict()
    fx, fy, cx, cy = cam.intrinsics
    camd = {"width_px": cam.width_px, "height_px": cam.height_px, "hfov_deg": spec.hfov_deg,
            "intrinsics_fx_fy_cx_cy": [fx, fy, cx, cy], "distortion": "none",
            "mount_offset_body_m": list(cam.mount_offset_body_m), "mount_rpy_deg": list(cam.mount_rpy_deg)}
    acts = A.action_table_spec(A.SPEED_MPS, A.DESCENT_MPS, spec.decision_rate_hz)
    obs.update(camera=camd, actions=acts, task=task or {"preset": "paper", "start_altitude_m": 2.8, "low_altitude_m": 0.53,
                                                       "cube_half_width_m": 0.15, "land_altitude_m": 0.2})
    card = {
        "format": CARD_FORMAT, "version": CARD_VERSION, "name": out.stem,
        "onnx": {"file": onnx_path.name, "sha256": sha256_file(onnx_path), "bytes": onnx_path.stat().st_size, "opset": 17,
                 "input": {"name": "obs", "dtype": "uint8", "shape": [None, *spec.shape], "layout": obs["layout"]},
                 "output": {"name": "q", "dtype": "float32", "shape": [None, A.N_ACTIONS],
                            "meaning": "negative direction error; greedy action = argmax"}},
        "observation": obs, "frame_stack": spec.frame_stack, "actions": acts, "descent_mps": A.DESCENT_MPS,
        "control_rate_hz": float(spec.decision_rate_hz), "camera": camd,
        "network": {"kind": "centroid servo (hand-written ONNX, not learned)", "threshold": threshold, "gain": gain, "stop_fraction": stop_fraction},
    }
    card_path = out.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=1))
    return card_path
