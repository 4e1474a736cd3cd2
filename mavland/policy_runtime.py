"""Torch-free policy runtime: a policy card (JSON) + its ONNX Q-network, run with onnxruntime.

The one loader of policy cards: `mavland eval --policy CARD.json`, the benchmark and the companion
app all read cards through `OnnxPolicy` / `load_policy`. Nothing here imports torch.

    pol = OnnxPolicy("policies/ddqn_landing.json")
    a = pol.act(obs)          # greedy action index, obs = the env's observation (uint8 array, or the
                              # {"frames", "telemetry"} dict of a card with telemetry inputs)
    q = pol.q_values(obs)     # (n_actions,) float32

Before the first inference the card and the model are cross-checked, and any mismatch raises
`PolicyCardError` (a ValueError) naming the file: the card's `onnx.sha256` must equal the file's
sha256 (a corrupt, truncated or swapped model fails here), onnxruntime must load the file, and
the model's input (name, uint8, shape) and output (n_actions) must equal the card's
`onnx.input` / `onnx.output` and `observation.shape` (and, for a card with telemetry inputs, the
second input float32 (N, n) equal to `onnx.telemetry_input` and `observation.telemetry`); the observation spec must parse, the card
must carry its action table and the task altitudes it was trained for (`observation.task`:
start, low and land altitude), which the companion flies by and never guesses.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mavkit.schema import Rule, from_table, number, options, table, text
from mavland.actions import table_from_spec
from mavland.observation import FRAMES_KEY, TELEMETRY_KEY, ObservationSpec, split_observation
from mavland.resources import find

__all__ = ["OnnxPolicy", "PolicyCardError", "CARD_FORMAT", "CARD_VERSION", "TASK_ALTITUDE_KEYS", "card_lineage", "load_policy",
           "sha256_file"]

CARD_FORMAT = "mavland-policy-card"
CARD_VERSION = 1


class PolicyCardError(ValueError):
    """The policy card or its ONNX model is missing, corrupt or inconsistent."""


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_card(card_path: str | Path) -> dict[str, Any]:
    """A policy card's JSON, checked for its format and version; one PolicyCardError naming the file otherwise."""
    card_path = find("policies", card_path)
    try:
        with open(card_path, encoding="utf-8") as fh:
            card = json.load(fh)
    except FileNotFoundError:
        raise PolicyCardError(f"{card_path}: policy card not found") from None
    except IsADirectoryError:
        raise PolicyCardError(f"{card_path}: a directory, not a policy card (.json)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyCardError(f"{card_path}: not a valid JSON policy card ({exc})") from None
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise PolicyCardError(f"{card_path}: not a {CARD_FORMAT} (format = {card.get('format') if isinstance(card, dict) else None!r})")
    if card.get("version") != CARD_VERSION:
        raise PolicyCardError(f"{card_path}: card version {card.get('version')!r}, this runtime reads {CARD_VERSION}")
    return card


def card_stages(card: dict[str, Any]) -> list[dict[str, Any]]:
    """A card's training stages in the order they ran (the card stores them newest first)."""
    return list(reversed((card.get("training") or {}).get("stages") or []))


def card_lineage(card_path: str | Path) -> list[dict[str, Any]]:
    """A policy card's stage (its ONNX file's sha256) then the stages its `training.stages` lists; one entry with
    `"missing": true` or the error when the card is not here or not readable (a card with no `training.stages`, exported
    before cards kept their lineage, gives its own stage and then a `"missing"` one). The trainer records it when a
    run starts from a card (`init_card` in its checkpoints), since a card's path is rewritten by the next export."""
    try:
        with open(card_path, encoding="utf-8") as fh:
            card = json.load(fh)
        first = {"checkpoint": str(card_path), "card": card["name"], "onnx_sha256": card["onnx"]["sha256"]}
        stages = card["training"].get("stages")
        # a card exported before cards kept their lineage: its own stage is known, the ones before it are not
        rest = list(stages) if stages is not None else [{"checkpoint": f"{card_path}: training.stages", "missing": True}]
    except FileNotFoundError:
        return [{"checkpoint": str(card_path), "missing": True}]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [{"checkpoint": str(card_path), "error": f"not a readable policy card ({exc!r})"}]
    return [first, *rest]


def ort_session(model: str | bytes, threads: int = 1, quiet: bool = False) -> Any:
    """The one way mavland opens an onnxruntime session (a card's file, or the trainer's live graph,
    `mavland.actor`): CPU, `threads` intra-op threads, sequential. `quiet`: warnings off."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    if quiet:
        so.log_severity_level = 3
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


@dataclass(frozen=True)
class CardTensor:
    """`onnx.input` / `output` / `telemetry_input`: a tensor of the graph (the card's other keys describe it)."""

    name: str = text(None, note="(the graph's tensor name)")
    shape: tuple = options((), Rule("integer", 1, optional=True))  # null: the batch axis
    fields: tuple = ()  # telemetry_input: observation.telemetry's names, in order


@dataclass(frozen=True)
class CardOnnx:
    """A card's `onnx` section: the model file, its sha256 and its tensors."""

    file: str = text(None, note="(the model file beside the card)")
    sha256: str = text(None, note="(the model file's sha256)")
    input: CardTensor = table(CardTensor, extra=True)
    output: CardTensor = table(CardTensor, extra=True)
    telemetry_input: CardTensor | None = table(CardTensor, optional=True, extra=True)


@dataclass(frozen=True)
class CardTask:
    """`observation.task`: the altitudes the card was trained for, which the companion flies by and never guesses
    (the section's other keys describe the task)."""

    start_altitude_m: float = number(None, 0.0)
    low_altitude_m: float = number(None, 0.0)
    land_altitude_m: float = number(None, 0.0)
    BELOW: ClassVar = (("land_altitude_m", "start_altitude_m"),)


TASK_ALTITUDE_KEYS = tuple(f.name for f in fields(CardTask))  # required in observation.task


class OnnxPolicy:
    """Greedy Q-policy from a policy card. `obs` has no batch axis (one env observation)."""

    def __init__(self, card_path: str | Path, threads: int = 1) -> None:
        self.card_path = find("policies", card_path)  # a path, or a shipped card's name (`ddqn_landing`)
        self.card: dict[str, Any] = read_card(self.card_path)
        self._read_card(self.card)
        if not self.onnx_path.exists():
            raise PolicyCardError(f"{self.card_path}: model file {self.onnx_path} not found")
        got_sha = sha256_file(self.onnx_path)
        if got_sha != self.onnx.sha256:
            raise PolicyCardError(
                f"{self.onnx_path}: sha256 {got_sha[:16]}... does not match the card's {self.onnx.sha256[:16]}... "
                "(corrupt, truncated or a different model than the card describes)"
            )
        try:
            self.session = ort_session(str(self.onnx_path), threads)
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
            raise PolicyCardError(f"{self.onnx_path}: onnxruntime cannot load the model ({exc})") from None
        self.threads = int(threads)
        self._check_model()

    def _read_card(self, card: dict[str, Any]) -> None:
        """The card's sections through their schemas (mavkit.schema), then the rules between them."""
        def error(where: str) -> Any:
            return lambda key, value, why: PolicyCardError(f"{self.card_path}: {where}{key} = {value!r}: {why}")

        self.onnx: CardOnnx = from_table(CardOnnx, card.get("onnx"), error("onnx."), extra=True)
        obs = card.get("observation")
        self.task: CardTask = from_table(CardTask, obs.get("task") if isinstance(obs, dict) else None,
                                         error("observation.task."), extra=True)
        try:
            self.obs_spec = ObservationSpec.from_dict(obs if isinstance(obs, dict) else {})
            self.action_table = table_from_spec(card.get("actions"))  # index -> (vx, vy, vz) m/s and yaw rate deg/s
        except (ValueError, TypeError) as exc:
            raise PolicyCardError(f"{self.card_path}: {exc}") from None
        self.obs_shape = tuple(self.obs_spec.shape)
        self.actions: dict[str, Any] = card["actions"]
        cam = card["observation"].get("camera", card.get("camera"))
        self.camera: dict[str, Any] = cam if isinstance(cam, dict) else {}
        self.onnx_path = (self.card_path.parent / self.onnx.file).resolve()
        self.input_name, self.output_name = self.onnx.input.name, self.onnx.output.name
        self.n_actions = int(self.onnx.output.shape[-1] or 0)
        tel = self.onnx.telemetry_input
        self.telemetry_input_name = None if tel is None else tel.name
        self.telemetry_fields: tuple[str, ...] = self.obs_spec.telemetry
        if (() if tel is None else tel.fields) != self.telemetry_fields:
            raise PolicyCardError(f"{self.card_path}: onnx.telemetry_input fields {list(tel.fields) if tel else []} disagree "
                                  f"with observation.telemetry {list(self.telemetry_fields)}")
        if list(self.onnx.input.shape[1:]) != list(self.obs_shape):
            raise PolicyCardError(f"{self.card_path}: onnx.input.shape {list(self.onnx.input.shape)} disagrees with "
                                  f"observation.shape {list(self.obs_shape)}")
        if self.action_table.n != self.n_actions:
            raise PolicyCardError(f"{self.card_path}: action table has {self.action_table.n} actions, the model outputs "
                                  f"{self.n_actions}")

    def _check_model(self) -> None:
        """The loaded graph against the card: input names, types and shapes, the output's width."""
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        want_names = [self.input_name] + ([self.telemetry_input_name] if self.telemetry_input_name else [])
        if [i.name for i in inputs] != want_names:
            raise PolicyCardError(f"{self.onnx_path}: model inputs {[i.name for i in inputs]} != card's {want_names}")
        if self.telemetry_input_name:
            ti = inputs[1]
            if ti.type != "tensor(float)" or not isinstance(ti.shape[-1], int) or ti.shape[-1] != len(self.telemetry_fields):
                raise PolicyCardError(f"{self.onnx_path}: telemetry input {ti.type} {ti.shape}, the card says float32 "
                                      f"(N, {len(self.telemetry_fields)})")
        if inputs[0].type != "tensor(uint8)":
            raise PolicyCardError(f"{self.onnx_path}: model input type {inputs[0].type}, the card says uint8")
        self.input_shape = list(inputs[0].shape)
        if [d if isinstance(d, int) else None for d in inputs[0].shape][1:] != list(self.obs_shape):
            raise PolicyCardError(f"{self.onnx_path}: model input shape {inputs[0].shape} != card observation.shape "
                                  f"{list(self.obs_shape)}")
        out_shape = next((x.shape for x in outputs if x.name == self.output_name), None)
        if out_shape is None:
            raise PolicyCardError(f"{self.onnx_path}: model outputs {[x.name for x in outputs]} lack the card's "
                                  f"{self.output_name!r}")
        if not isinstance(out_shape[-1], int) or out_shape[-1] != self.n_actions:
            raise PolicyCardError(f"{self.onnx_path}: model output shape {out_shape} != card's {self.n_actions} actions")

    # ------------------------------------------------------------------ API
    @property
    def observation_spec(self) -> dict[str, Any]:
        return self.card["observation"]

    @property
    def start_altitude_m(self) -> float:
        return self.task.start_altitude_m

    @property
    def low_altitude_m(self) -> float:
        return self.task.low_altitude_m

    @property
    def land_altitude_m(self) -> float:
        return self.task.land_altitude_m

    @property
    def decision_rate_hz(self) -> float:
        return float(self.obs_spec.decision_rate_hz)

    def _feeds(self, obs: Any, batched: bool) -> dict[str, np.ndarray]:
        frames, tel = split_observation(obs)
        frames = np.asarray(frames)
        got = frames.shape[1:] if batched else frames.shape
        if got != self.obs_shape:
            raise ValueError(f"observation shape {frames.shape} != policy input {self.obs_shape} (card {self.card_path})")
        if frames.dtype != np.uint8:
            raise ValueError(f"observation dtype {frames.dtype}: the policy takes the env's uint8 array")
        feeds = {self.input_name: np.ascontiguousarray(frames if batched else frames[None])}
        if (tel is None) != (self.telemetry_input_name is None):
            raise ValueError(f"the card takes telemetry {list(self.telemetry_fields)}; the observation has "
                             f"{'none' if tel is None else 'some'} (card {self.card_path})")
        if tel is not None:
            t = np.asarray(tel, dtype=np.float32)
            if t.shape[-1:] != (len(self.telemetry_fields),) or not np.all(np.isfinite(t)):
                raise ValueError(f"telemetry {t.shape} must hold {len(self.telemetry_fields)} finite values "
                                 f"{list(self.telemetry_fields)}")
            feeds[self.telemetry_input_name] = np.ascontiguousarray(t if batched else t[None])  # type: ignore[index]
        return feeds

    def q_values(self, obs: Any) -> np.ndarray:
        out = self.session.run([self.output_name], self._feeds(obs, batched=False))[0]
        return out[0].astype(np.float32, copy=False)

    def q_values_batch(self, obs: Any) -> np.ndarray:
        return self.session.run([self.output_name], self._feeds(obs, batched=True))[0]

    def act(self, obs: Any) -> int:
        return int(np.argmax(self.q_values(obs)))

    def zero_observation(self) -> Any:
        """An all-zero observation this card takes (frames, and telemetry where it has inputs): for dry runs."""
        frames = np.zeros(self.obs_shape, np.uint8)
        if not self.telemetry_fields:
            return frames
        return {FRAMES_KEY: frames, TELEMETRY_KEY: np.zeros(len(self.telemetry_fields), np.float32)}

    def __repr__(self) -> str:
        return f"OnnxPolicy({str(self.card_path)!r}, obs {self.obs_shape}, {self.n_actions} actions)"


def load_policy(card_path: str | Path, threads: int = 1) -> OnnxPolicy:
    """`OnnxPolicy` from a card (an `.onnx` path means the card beside it) after a dry run: the graph
    must take the card's observation and give one finite Q-value per action. `PolicyCardError` otherwise."""
    p = find("policies", card_path)
    if p.suffix == ".onnx":
        p = p.with_suffix(".json")
    pol = OnnxPolicy(p, threads=threads)
    try:
        q = pol.q_values(pol.zero_observation())
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types; all mean "cannot fly"
        raise PolicyCardError(f"{pol.onnx_path}: inference on a {pol.obs_shape} uint8 observation (the card's) failed: "
                              f"{type(exc).__name__}: {exc}") from None
    if q.shape != (pol.n_actions,) or not np.all(np.isfinite(q)):
        raise PolicyCardError(f"{pol.onnx_path}: output {q.shape} is not {pol.n_actions} finite Q-values")
    return pol
