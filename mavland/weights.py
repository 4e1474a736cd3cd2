"""Weights a run starts from (`init_from`): a run's checkpoint or a shipped policy card, read into this run's network,
and the two network changes a start may bridge (a first layer upsampled to twice the pixels, telemetry inputs
appended). Everything here only reads files and builds state dicts; `mavland.train` loads the result."""

from __future__ import annotations

import logging
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mavland.agent import UPSAMPLED_SIZES, QNetwork, upsample_first_conv
from mavland.observation import FRAMES_KEY, TELEMETRY_KEY

__all__ = ["load_init_weights", "extend_telemetry_inputs", "card_net_kwargs", "card_weights"]

log = logging.getLogger(__name__)


def load_init_weights(path: str | Path, net_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The online weights of checkpoint `path` (a run's best.pt / cand_*.pt / final.pt / checkpoint.pt, or a
    policy card's .json, see `card_weights`) for a network built with `net_kwargs`; ValueError naming the key
    and the difference when it was built otherwise. Two other networks it accepts: the upsampling one
    (`mavland.agent.UPSAMPLED_SIZES`: "small_x2" at twice the pixels of a "small" one, all else equal), whose
    first layer is then `upsample_first_conv` of the old one's; and one with telemetry inputs appended after
    the old ones (all else equal), whose new inputs start with zero weights (`extend_telemetry_inputs`)."""
    p = Path(path)
    if p.suffix == ".json":
        theirs, weights = card_weights(p)
    else:
        try:
            ck = torch.load(p, map_location="cpu", weights_only=False)
            weights = ck["online"]
        except (OSError, KeyError, TypeError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
            raise ValueError(f"config key 'init_from' = {str(path)!r}: not a readable mavland checkpoint ({exc})") from None
        theirs = ck.get("net_kwargs")
    if theirs is None:  # a checkpoint from before net_kwargs were recorded: load_state_dict judges it
        return weights
    factor = _upsampling_factor(theirs, net_kwargs)
    if factor is not None:
        log.info("init_from %s: its %s network at %s px, upsampled x%d to this run's %s at %s px (first layer spread "
                 "over %dx%d pixels)", path, theirs["size"], theirs["obs_shape"][-1], factor, net_kwargs["size"],
                 net_kwargs["obs_shape"][-1], factor, factor)
        return upsample_first_conv(weights, factor)
    added = _added_telemetry(theirs, net_kwargs)
    if added:
        log.info("init_from %s: its %d telemetry inputs, and %d more appended here with zero weights (the network "
                 "starts as it was)", path, len(theirs["telemetry_scale"]), added)
        return extend_telemetry_inputs(weights, tuple(net_kwargs["telemetry_scale"]))
    _refuse_another_network(path, theirs, net_kwargs)
    return weights


def _added_telemetry(theirs: dict[str, Any], ours: dict[str, Any]) -> int:
    """How many telemetry inputs `ours` appends to `theirs` (all else equal, theirs' scales a proper prefix), else 0."""
    a, b = tuple(theirs.get("telemetry_scale", ())), tuple(ours.get("telemetry_scale", ()))
    if not a or len(b) <= len(a) or tuple(float(v) for v in b[:len(a)]) != tuple(float(v) for v in a):
        return 0
    rest = {k: v for k, v in ours.items() if k != "telemetry_scale"}
    return len(b) - len(a) if all(_plain(theirs.get(k)) == _plain(v) for k, v in rest.items()) else 0


def extend_telemetry_inputs(weights: dict[str, Any], scales: tuple[float, ...]) -> dict[str, Any]:
    """`weights` with telemetry inputs appended: zero columns in the telemetry layer for the new fields (so the
    Q-values do not change until training moves them), and the inverse scales of all of `scales`."""
    w = weights["telemetry_embed.0.weight"]
    out = dict(weights)
    out["telemetry_embed.0.weight"] = torch.cat([w, torch.zeros(w.shape[0], len(scales) - w.shape[1], dtype=w.dtype)], dim=1)
    out["telemetry_inv_scale"] = torch.tensor([1.0 / v for v in scales], dtype=weights["telemetry_inv_scale"].dtype)
    return out


def _upsampling_factor(theirs: dict[str, Any], ours: dict[str, Any]) -> int | None:
    """k when `ours` is UPSAMPLED_SIZES' upsampling of `theirs` by k at k x its pixels (all else equal), else None."""
    small, k = UPSAMPLED_SIZES.get(str(ours.get("size")), (None, 0))
    if small is None or theirs.get("size") != small:
        return None
    shape_t, shape_o = tuple(theirs["obs_shape"]), tuple(ours["obs_shape"])
    layout = str(ours.get("obs_layout", "KHW"))
    if len(shape_t) != len(layout) or len(shape_o) != len(layout):
        return None
    want = tuple(n * k if axis in "HW" else n for axis, n in zip(layout, shape_t))
    rest = {key: v for key, v in ours.items() if key not in ("size", "obs_shape")}
    same = all(_plain(theirs.get(key)) == _plain(v) for key, v in rest.items())
    return k if shape_o == want and same else None


def _refuse_another_network(path: str | Path, theirs: dict[str, Any], net_kwargs: dict[str, Any]) -> None:
    diff = {k: (theirs.get(k), v) for k, v in net_kwargs.items() if _plain(theirs.get(k)) != _plain(v)}
    if diff:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: its network differs from this run's "
                         + ", ".join(f"{k}: {a!r} there, {b!r} here" for k, (a, b) in diff.items()))


def card_net_kwargs(card: dict[str, Any]) -> dict[str, Any]:
    """The `QNetwork` keyword arguments a policy card's network was built with (its observation, actions and
    network sections; telemetry scales from `observation.telemetry_inputs`)."""
    obs, net = card["observation"], card["network"]
    kw: dict[str, Any] = dict(obs_shape=tuple(int(s) for s in obs["shape"]), n_actions=int(card["actions"]["n"]),
                              obs_layout=str(net["obs_layout"]), dueling=bool(net["dueling"]), size=str(net["size"]))
    if obs.get("telemetry_inputs"):
        kw["telemetry_scale"] = tuple(float(t["scale"]) for t in obs["telemetry_inputs"])
    return kw


def card_weights(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A shipped policy card's network (`card_net_kwargs`) and its weights as that network's state dict
    (`policies/<name>.json` + its ONNX file), so a card can be fine-tuned without the run directory that trained
    it (run directories are not kept; cards are). The ONNX initializers carry the state dict's names
    (`mavland.export.export_onnx`); every tensor must load (strict), and the rebuilt network must give the ONNX
    file's own Q-values (onnxruntime) on a fixed random batch to 1e-4, else ValueError."""
    import onnx
    from onnx import numpy_helper

    from mavland.policy_runtime import OnnxPolicy, PolicyCardError

    try:
        pol = OnnxPolicy(path)
        net_kwargs = card_net_kwargs(pol.card)
        net = QNetwork(**net_kwargs)
    except (PolicyCardError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: not a usable policy card ({exc})") from None
    inits = {i.name: torch.from_numpy(numpy_helper.to_array(i).copy()) for i in onnx.load(str(pol.onnx_path)).graph.initializer}
    want = net.state_dict()
    try:
        net.load_state_dict({k: inits[k] for k in want}, strict=True)
    except (KeyError, RuntimeError) as exc:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: its ONNX file lacks or reshapes a weight ({exc})") from None
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(8, *net_kwargs["obs_shape"]), dtype=np.uint8)
    n_tel = len(net_kwargs.get("telemetry_scale", ()))
    tel = rng.uniform(-0.3, 3.0, size=(8, n_tel)).astype(np.float32)
    obs = {FRAMES_KEY: frames, TELEMETRY_KEY: tel} if n_tel else frames
    with torch.no_grad():
        ours = net(*(torch.from_numpy(frames),) + ((torch.from_numpy(tel),) if n_tel else ())).numpy()
    ref = pol.q_values_batch(obs)
    err = float(np.max(np.abs(ours - ref)))
    if not err <= 1e-4:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: the weights read back give Q-values "
                         f"{err:.2g} from the ONNX file's own (expected < 1e-4)")
    return net_kwargs, net.state_dict()


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, (tuple, list)) else v
