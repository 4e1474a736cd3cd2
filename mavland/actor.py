"""The trainer's greedy action selection: the online network's own ONNX graph, run by onnxruntime on the
network's live weights.

At one observation a step, torch's eager conv calls cost ~0.5 ms against ~0.1 ms for onnxruntime on the
same graph (tools/bench_learning.py, 1 thread), about an eighth of a training step. The graph is exported
once (`mavland.export.onnx_graph(weights_as_inputs=True)`: every parameter stays an overridable
initializer) and each call feeds the parameters as numpy views of the tensors' own memory. Adam's fused
step and `load_state_dict` write those tensors in place, so every call sees the weights of that moment,
with nothing copied (a test checks the Q-values against the torch network after updates).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mavland.agent import QNetwork, as_network_input
from mavland.export import INPUT_NAME, OUTPUT_NAME, TELEMETRY_INPUT_NAME, onnx_graph
from mavland.policy_runtime import ort_session

__all__ = ["OnnxActor"]


class OnnxActor:
    """Q-values of one observation (no batch axis) of a live `QNetwork`, by onnxruntime (1 thread).

    `snapshot=True` (the trainer's overlap_updates): the actor reads its own copy of the weights, refreshed by
    `publish()`, so an update running on another thread never changes them mid-step."""

    def __init__(self, net: QNetwork, snapshot: bool = False) -> None:
        self.net = net
        self.snapshot = bool(snapshot)
        # quiet: the weights are meant to be inputs, no warning for each
        self.session = ort_session(onnx_graph(net, weights_as_inputs=True), threads=1, quiet=True)
        tensors = dict(net.named_parameters()) | dict(net.named_buffers())
        overridable = {i.name for i in self.session.get_overridable_initializers()}
        missing = sorted(set(tensors) - overridable)
        if missing:  # a parameter folded into a constant would go stale after the first update
            raise RuntimeError(f"OnnxActor: the exported graph does not take {missing} as inputs")
        for name, t in tensors.items():
            if not (t.dtype.is_floating_point and t.is_contiguous() and t.device.type == "cpu"):
                raise RuntimeError(f"OnnxActor: {name} is not a contiguous CPU float tensor")
        # numpy views sharing each tensor's memory (no copy, now or later), or the snapshot's
        self._copies = {name: t.detach().clone() for name, t in tensors.items()} if self.snapshot else {}
        self._weights = {name: (self._copies.get(name, t)).detach().numpy() for name, t in tensors.items()}
        self._pointers = {name: t.data_ptr() for name, t in tensors.items()}

    def publish(self) -> None:
        """Snapshot mode: copy the network's weights of now into what the actor reads (else nothing to do)."""
        if self.snapshot:
            with torch.no_grad():
                tensors = dict(self.net.named_parameters()) | dict(self.net.named_buffers())
                for name, copy in self._copies.items():
                    copy.copy_(tensors[name])

    def q_values(self, obs: Any) -> np.ndarray:
        """(n_actions,) float32 Q-values of one env observation (frames, or frames + telemetry)."""
        frames, telemetry = as_network_input(obs, self.net, batched=False)
        feeds: dict[str, np.ndarray] = dict(self._weights)
        feeds[INPUT_NAME] = frames.numpy()
        if telemetry is not None:
            feeds[TELEMETRY_INPUT_NAME] = telemetry.numpy()
        return self.session.run([OUTPUT_NAME], feeds)[0][0]

    def still_shares_weights(self) -> bool:
        """True while every parameter still lives where the views point (no tensor was replaced)."""
        tensors = dict(self.net.named_parameters()) | dict(self.net.named_buffers())
        return all(t.data_ptr() == self._pointers[name] for name, t in tensors.items())
