"""Load the policy (torch-free) and validate its card against the camera and action config.

Runs BEFORE arming: any mismatch or a corrupt card / ONNX file raises `PolicyCardError` with every
problem listed, and the app never arms.

Checked (card value vs what this flight will feed / send):
  * ONNX: loads in onnxruntime; input shape == card observation shape (frame_stack*C, H, W);
    output size == action count;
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

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavland import actions as A
from mavland.observation import ObservationSpec

__all__ = ["PolicyCardError", "LoadedPolicy", "load_policy", "validate_card"]


class PolicyCardError(RuntimeError):
    """The policy card / ONNX cannot fly this vehicle; raised before arming."""


@dataclass
class LoadedPolicy:
    card_path: Path
    card: dict[str, Any]
    obs_spec: ObservationSpec
    actions: dict[str, Any]
    task: dict[str, Any]
    camera: dict[str, Any]
    runtime: Any  # has act(obs) -> int and q_values(obs) -> (n,) array

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.runtime.q_values(obs), dtype=np.float32).reshape(-1)

    @property
    def start_altitude_m(self) -> float:
        return float(self.task.get("start_altitude_m", 2.8))

    @property
    def land_altitude_m(self) -> float:
        return float(self.task.get("land_altitude_m", 0.2))

    @property
    def low_altitude_m(self) -> float:
        return float(self.task.get("low_altitude_m", 0.53))

    @property
    def decision_rate_hz(self) -> float:
        return float(self.obs_spec.decision_rate_hz)


def _find(card: dict, key: str) -> Any:
    """A section of the card wherever the card format puts it (top level or under observation)."""
    for where in (card, card.get("observation") or {}, card.get("observation_spec") or {}):
        if isinstance(where, dict) and key in where:
            return where[key]
    return None


class _OrtRuntime:
    """Minimal onnxruntime runner (used when `mavland.policy_runtime` is not available)."""

    def __init__(self, onnx_path: Path, threads: int = 1) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        self.sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
        i = self.sess.get_inputs()[0]
        self.input_name = i.name
        self.input_shape = list(i.shape)
        self.float_input = "float" in i.type
        self.output_name = self.sess.get_outputs()[0].name

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        x = obs[None]
        if self.float_input:
            x = x.astype(np.float32)
        return self.sess.run([self.output_name], {self.input_name: x})[0][0]

    def act(self, obs: np.ndarray) -> int:
        return int(np.argmax(self.q_values(obs)))


def _onnx_path(card_path: Path, card: dict) -> Path:
    for key in ("onnx", "onnx_path", "model", "file"):
        v = card.get(key)
        if isinstance(v, dict):
            v = v.get("path") or v.get("file")
        if isinstance(v, str):
            return (card_path.parent / v).resolve()
    if card_path.suffix == ".onnx":
        return card_path
    return card_path.with_suffix(".onnx")


def load_policy(card_path: str | Path, threads: int = 1) -> LoadedPolicy:
    """Parse the card, open the ONNX session; `PolicyCardError` on any problem."""
    p = Path(card_path)
    if p.suffix == ".onnx":
        p = p.with_suffix(".json")
    if not p.is_file():
        raise PolicyCardError(f"policy card {p} does not exist")
    try:
        card = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise PolicyCardError(f"policy card {p} is not valid JSON: {exc}") from None
    if not isinstance(card, dict):
        raise PolicyCardError(f"policy card {p}: expected a JSON object")
    obs_d = card.get("observation") if isinstance(card.get("observation"), dict) else card
    try:
        spec = ObservationSpec.from_dict(obs_d)
    except (ValueError, TypeError) as exc:
        raise PolicyCardError(f"policy card {p}: bad observation spec: {exc}") from None
    acts = _find(card, "actions")
    task = _find(card, "task") or {}
    cam = _find(card, "camera") or {}
    if not isinstance(acts, dict):
        raise PolicyCardError(f"policy card {p}: no action table ('actions')")
    runtime = None
    onnx_path = _onnx_path(p, card)
    if not onnx_path.is_file():
        raise PolicyCardError(f"policy card {p}: its ONNX file {onnx_path} does not exist")
    try:
        try:
            from mavland.policy_runtime import OnnxPolicy  # the learning side's torch-free runtime
        except ImportError:
            OnnxPolicy = None
        if OnnxPolicy is not None:
            runtime = OnnxPolicy(p)
        else:
            runtime = _OrtRuntime(onnx_path, threads)
    except PolicyCardError:
        raise
    except ValueError as exc:  # mavland.policy_runtime.PolicyCardError: it names the file and the problem
        raise PolicyCardError(f"policy refused: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types for corrupt files
        raise PolicyCardError(f"policy {onnx_path}: onnxruntime cannot load it ({type(exc).__name__}: {exc})") from None
    pol = LoadedPolicy(p, card, spec, acts, task, cam, runtime)
    # A dry run proves the graph accepts the card's observation and yields one Q per action.
    try:
        q = pol.q_values(np.zeros(spec.shape, np.uint8))
    except Exception as exc:  # noqa: BLE001
        raise PolicyCardError(
            f"policy {onnx_path}: inference on a {spec.shape} uint8 observation (the card's) failed: {type(exc).__name__}: {exc}"
        ) from None
    n = int(acts.get("n", A.N_ACTIONS))
    if q.shape != (n,) or not np.all(np.isfinite(q)):
        raise PolicyCardError(f"policy {onnx_path}: output {q.shape} is not {n} finite Q-values")
    return pol


def validate_card(pol: LoadedPolicy, *, source_hfov_deg: float | None, sim_camera=None,
                  world_control_rate_hz: float | None = None, app_rate_hz: float | None = None,
                  speed_mps: float = A.SPEED_MPS, descent_mps: float = A.DESCENT_MPS) -> list[str]:
    """Every way the card disagrees with this flight's camera and actions; raises if any."""
    problems: list[str] = []
    spec, acts = pol.obs_spec, pol.actions
    # ONNX input shape vs card shape
    shp = getattr(pol.runtime, "input_shape", None)
    if shp is None:
        sess = getattr(pol.runtime, "session", None) or getattr(pol.runtime, "sess", None)
        if sess is not None:
            shp = list(sess.get_inputs()[0].shape)
    if shp is not None:
        dims = [d for d in shp[1:]] if len(shp) == 4 else shp
        if all(isinstance(d, int) for d in dims) and tuple(dims) != spec.shape:
            problems.append(f"input shape: ONNX takes {tuple(dims)}, card observation is {spec.shape}")
    # action table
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
