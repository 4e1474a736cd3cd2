"""Q-networks and the DQN / Double-DQN targets and loss (the paper's improved DQN and its baseline).

Reads top to bottom, CleanRL style:

1. `Preprocess`  uint8 env observation -> float (B, K*C, H, W) in [0, 1]; part of the network so the
   exported ONNX graph takes the env's raw uint8 array.
2. `QNetwork`    three conv layers, then either two fully connected streams (dueling: V and A,
   Q = V + A - mean_a A, Wang et al. 2016) or one stream (plain DQN, Mnih et al. 2015).
3. `dqn_target` / `double_dqn_target` / `advantage_learning_target` / `td_loss`  the bootstrap targets and the Huber loss.
4. `LinearSchedule`  epsilon.
5. `load_checkpoint_policy(path)`  a greedy policy (`act`, `q_values`) from a training checkpoint.

Network sizes (`NET_SIZES`), for K stacked frames of C channels at H x W pixels:

    small  : conv 16 8x8/4, conv 32 4x4/2, conv 32 3x3/1 (ReLU), each stream FC 256 -> out
             64x64 grey x4: 0.29 M parameters (dueling)
    nature : conv 32 8x8/4, conv 64 4x4/2, conv 64 3x3/1 (ReLU), each stream FC 512 -> out
             84x84 grey x4: 3.3 M parameters (dueling) -- the Nature-DQN trunk

Telemetry inputs (`telemetry_scale` non-empty; `mavland.observation.TELEMETRY_FIELDS`): the float32
vector is divided by its scales, embedded by one FC layer of 64 units (ReLU) and concatenated to the
flattened conv features before the head; the exported ONNX graph then takes it as a second input.

The dueling head is two FC streams each `hidden -> hidden -> {1 | n_actions}`; the plain head is one
stream `hidden -> n_actions`. `small` is the default: it learned as well per env step as `nature`
on this task and is 4-5x faster per wall-clock minute on a 1-core CPU (see docs/TRAINING.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from mavkit.errors import one_line
from mavland.observation import split_observation
from mavland.replay_buffer import ReplayBuffer, ReplaySamples  # re-exported: the agent's memory

__all__ = [
    "NET_SIZES",
    "OBS_LAYOUTS",
    "Preprocess",
    "QNetwork",
    "dqn_target",
    "paired_q_values",
    "double_dqn_target",
    "td_loss",
    "advantage_learning_target",
    "large_margin_loss",
    "UpdateStats",
    "make_optimizer",
    "gradient_step",
    "LinearSchedule",
    "PiecewiseSchedule",
    "TorchPolicy",
    "as_network_input",
    "load_checkpoint_policy",
    "read_checkpoint",
    "upsample_first_conv",
    "UPSAMPLED_SIZES",
    "ReplayBuffer",
    "ReplaySamples",
]

# (conv channels, conv kernels, conv strides, hidden units of each FC stream)
NET_SIZES: dict[str, tuple[tuple[int, int, int], tuple[int, int, int], tuple[int, int, int], int]] = {
    "small": ((16, 32, 32), (8, 4, 3), (4, 2, 1), 256),
    "nature": ((32, 64, 64), (8, 4, 3), (4, 2, 1), 512),
    # "small" for twice its input resolution: the first layer's kernel and stride doubled, so every feature map
    # after it has "small"'s size at twice the pixels, and a "small" network carries over (`upsample_first_conv`)
    "small_x2": ((16, 32, 32), (16, 4, 3), (8, 2, 1), 256),
    # "small" with 8 first-layer kernels: that layer is most of an update's and an action's time, and on this core
    # (oneDNN, AVX2) 16 kernels of 8x8/4 cost 1.8x what 8 do (docs/TRAINING.md "A faster learner")
    "lean": ((8, 32, 32), (8, 4, 3), (4, 2, 1), 256),
}
# size -> (the size it upsamples, the factor): `upsample_first_conv` turns the second's weights into the first's
UPSAMPLED_SIZES: dict[str, tuple[str, int]] = {"small_x2": ("small", 2)}

TELEMETRY_EMBED = 64  # units of the telemetry embedding layer

# How the env lays out one observation (no batch axis): K = frame stack, C = colour channels.
OBS_LAYOUTS = ("KHW", "KHWC", "KCHW", "HWC", "CHW")


# --------------------------------------------------------------------------------- 1. preprocess
class Preprocess(nn.Module):
    """uint8 (B, *obs_shape) in `layout` -> float32 (B, K*C, H, W) scaled to [0, 1].

    "KHW" grey stack, "KHWC" stack of RGB frames channel-last, "KCHW" stack channel-first,
    "HWC"/"CHW" stack already folded into channels.
    """

    def __init__(self, obs_shape: tuple[int, ...], layout: str) -> None:
        super().__init__()
        if layout not in OBS_LAYOUTS:
            raise ValueError(f"obs_layout={layout!r}: must be one of {OBS_LAYOUTS}")
        if len(obs_shape) != len(layout):
            raise ValueError(f"obs_layout={layout!r} needs a {len(layout)}-d observation, got shape {tuple(obs_shape)}")
        self.layout = layout
        self.obs_shape = tuple(int(s) for s in obs_shape)
        dims = dict(zip(layout, self.obs_shape))
        self.out_channels = dims.get("K", 1) * dims.get("C", 1)
        self.height, self.width = dims["H"], dims["W"]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # in place on the fresh float copy: one pass less over the batch (the input needs no grad)
        x = obs.to(torch.float32).mul_(1.0 / 255.0)
        b = x.shape[0]
        if self.layout == "KHWC":
            x = x.permute(0, 1, 4, 2, 3)  # B K C H W
        elif self.layout == "HWC":
            x = x.permute(0, 3, 1, 2)
        return x.reshape(b, self.out_channels, self.height, self.width)


# ----------------------------------------------------------------------------------- 2. network
class QNetwork(nn.Module):
    def __init__(
        self,
        obs_shape: tuple[int, ...],
        n_actions: int,
        *,
        obs_layout: str = "KHW",
        dueling: bool = True,
        size: str = "small",
        telemetry_scale: tuple[float, ...] = (),
    ) -> None:
        super().__init__()
        telemetry_scale = tuple(float(v) for v in telemetry_scale)
        if any(not (v > 0 and np.isfinite(v)) for v in telemetry_scale):
            raise ValueError(f"telemetry_scale={telemetry_scale}: every scale must be a finite number > 0")
        if size not in NET_SIZES:
            raise ValueError(f"net_size={size!r}: must be one of {sorted(NET_SIZES)}")
        if n_actions < 1:
            raise ValueError(f"n_actions={n_actions}: must be >= 1")
        channels, kernels, strides, hidden = NET_SIZES[size]
        self.kwargs = dict(obs_shape=tuple(int(s) for s in obs_shape), n_actions=int(n_actions), obs_layout=obs_layout, dueling=bool(dueling), size=size)
        if telemetry_scale:  # absent from camera-only kwargs: their checkpoints stay as they were
            self.kwargs["telemetry_scale"] = telemetry_scale
        self.telemetry_dim = len(telemetry_scale)
        self.dueling = bool(dueling)
        self.n_actions = int(n_actions)
        self.preprocess = Preprocess(obs_shape, obs_layout)
        layers: list[nn.Module] = []
        c_in = self.preprocess.out_channels
        for c, k, s in zip(channels, kernels, strides):
            layers += [nn.Conv2d(c_in, c, k, s), nn.ReLU()]
            c_in = c
        layers.append(nn.Flatten())
        self.trunk = nn.Sequential(*layers)
        min_px = 1
        for k, s in zip(reversed(kernels), reversed(strides)):
            min_px = (min_px - 1) * s + k
        if min(self.preprocess.height, self.preprocess.width) < min_px:
            spec = "-".join(f"{k}/{s}" for k, s in zip(kernels, strides))
            raise ValueError(f"obs_shape={tuple(obs_shape)}: images must be at least {min_px}x{min_px} px for the {spec} conv trunk")
        with torch.no_grad():
            dummy = torch.zeros(1, self.preprocess.out_channels, self.preprocess.height, self.preprocess.width)
            n_flat = int(self.trunk(dummy).shape[1])
        if self.telemetry_dim:
            self.register_buffer("telemetry_inv_scale", torch.tensor([1.0 / v for v in telemetry_scale]))
            self.telemetry_embed = nn.Sequential(nn.Linear(self.telemetry_dim, TELEMETRY_EMBED), nn.ReLU())
            n_flat += TELEMETRY_EMBED
        if self.dueling:
            self.value = nn.Sequential(nn.Linear(n_flat, hidden), nn.ReLU(), nn.Linear(hidden, 1))
            self.advantage = nn.Sequential(nn.Linear(n_flat, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))
        else:
            self.q = nn.Sequential(nn.Linear(n_flat, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))

    @staticmethod
    def aggregate(value: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
        """Dueling aggregation Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a') (Wang et al. eq. 9)."""
        return value + advantage - advantage.mean(dim=1, keepdim=True)

    def forward(self, obs: torch.Tensor, telemetry: torch.Tensor | None = None) -> torch.Tensor:
        """uint8 observations (B, *obs_shape) [+ float32 telemetry (B, telemetry_dim)] -> Q-values (B, n_actions)."""
        return self.head(self.trunk(self.preprocess(obs)), telemetry)

    def head(self, h: torch.Tensor, telemetry: torch.Tensor | None = None) -> torch.Tensor:
        """Flattened conv features (B, n_flat) [+ telemetry] -> Q-values (B, n_actions)."""
        if self.telemetry_dim:
            if telemetry is None:
                raise ValueError(f"this network takes {self.telemetry_dim} telemetry inputs beside the frames")
            h = torch.cat([h, self.telemetry_embed(telemetry.to(torch.float32) * self.telemetry_inv_scale)], dim=1)
        elif telemetry is not None:
            raise ValueError("this network takes no telemetry input")
        if self.dueling:
            return self.aggregate(self.value(h), self.advantage(h))
        return self.q(h)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


@torch.no_grad()
def paired_q_values(a: QNetwork, b: QNetwork, obs: torch.Tensor,
                    telemetry: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """`(a(obs, telemetry), b(obs, telemetry))` for two networks of one architecture (Double DQN's online and target
    nets at s'), with both conv trunks run as one: the first layer's kernels of both side by side on the one
    input, each later layer as a two-group conv, then each network's own head. The same values as two calls, to
    float rounding (a test); on this core in about half the time of the two trunks, since oneDNN runs 32 first-layer
    kernels in little more than the time of 16."""
    if a.kwargs != b.kwargs:
        raise ValueError(f"paired_q_values: two different networks ({a.kwargs} and {b.kwargs})")
    x = a.preprocess(obs)
    convs = [(ma, mb) for ma, mb in zip(a.trunk, b.trunk) if isinstance(ma, nn.Conv2d)]
    for i, (ca, cb) in enumerate(convs):
        x = F.conv2d(x, torch.cat([ca.weight, cb.weight]), torch.cat([ca.bias, cb.bias]), stride=ca.stride,
                     padding=ca.padding, groups=1 if i == 0 else 2).relu_()
    ha, hb = x.chunk(2, dim=1)
    return a.head(ha.flatten(1), telemetry), b.head(hb.flatten(1), telemetry)


def upsample_first_conv(state: dict[str, torch.Tensor], factor: int) -> dict[str, torch.Tensor]:
    """A network's state dict for the size that upsamples it by `factor` (UPSAMPLED_SIZES): each first-layer
    kernel weight spread over factor x factor pixels at 1 / factor^2 each; every other tensor as it was. On a
    frame whose factor x factor blocks average to the old network's frame, the new network gives the old one's
    Q-values (a conv is linear in its input; tested), so training at the higher resolution starts from the old
    policy and can learn what the finer pixels show."""
    if factor < 1:
        raise ValueError(f"factor={factor}: must be >= 1")
    out = dict(state)
    w = state["trunk.0.weight"]
    out["trunk.0.weight"] = w.repeat_interleave(factor, dim=2).repeat_interleave(factor, dim=3) / float(factor * factor)
    return out


# ----------------------------------------------------------------------------------- 3. targets
@torch.no_grad()
def dqn_target(rewards: torch.Tensor, discounts: torch.Tensor, next_q_target: torch.Tensor) -> torch.Tensor:
    """Original DQN (Mnih et al. 2015): y = r + discount * max_a Q_target(s', a).

    `discounts` is gamma**n for an n-step return and 0 where the episode terminated."""
    return rewards + discounts * next_q_target.max(dim=1).values


@torch.no_grad()
def double_dqn_target(
    rewards: torch.Tensor, discounts: torch.Tensor, next_q_online: torch.Tensor, next_q_target: torch.Tensor
) -> torch.Tensor:
    """Double DQN (van Hasselt et al. 2016; the paper's eq. 6): the online net picks the action,
    the target net values it: y = r + discount * Q_target(s', argmax_a Q_online(s', a))."""
    best = next_q_online.argmax(dim=1, keepdim=True)
    return rewards + discounts * next_q_target.gather(1, best).squeeze(1)


@torch.no_grad()
def advantage_learning_target(y: torch.Tensor, q_target: torch.Tensor, actions: torch.Tensor, alpha: float) -> torch.Tensor:
    """Advantage learning (Bellemare et al. 2016, "Increasing the action gap"): y - alpha * (max_b Q_target(s, b)
    - Q_target(s, a)). The greedy action's target is unchanged and every other action's is lowered by alpha
    times its gap, so the fixed point keeps the optimal actions and widens the gaps between them and the rest
    (by 1 / (1 - alpha)). `q_target` is the target net at s, the sample's first state (of an n-step return)."""
    gap = q_target.max(dim=1).values - q_target.gather(1, actions.long().unsqueeze(1)).squeeze(1)
    return y - alpha * gap


def td_loss(
    online: QNetwork,
    target: QNetwork,
    obs: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
    next_obs: torch.Tensor,
    discounts: torch.Tensor,
    *,
    double: bool,
    huber_delta: float = 1.0,
    telemetry: torch.Tensor | None = None,
    next_telemetry: torch.Tensor | None = None,
    advantage_learning: float = 0.0,
    q: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Huber TD loss for one minibatch. Returns (loss, td_error per sample, Q(s, a) per sample).
    `advantage_learning` > 0 applies `advantage_learning_target` (one more target-net pass, at s).
    `q`: the online net's Q-values at `obs` (with their graph) when the caller has them already (a margin
    loss on the same rows), so the batch is not passed through the network twice."""
    with torch.no_grad():
        if double:  # both nets at s': one paired pass
            next_q_online, next_q_target = paired_q_values(online, target, next_obs, next_telemetry)
            y = double_dqn_target(rewards, discounts, next_q_online, next_q_target)
        else:
            y = dqn_target(rewards, discounts, target(next_obs, next_telemetry))
        if advantage_learning > 0.0:
            y = advantage_learning_target(y, target(obs, telemetry), actions, advantage_learning)
    q_sa = (online(obs, telemetry) if q is None else q).gather(1, actions.long().unsqueeze(1)).squeeze(1)
    td = y - q_sa
    loss = F.huber_loss(q_sa, y, delta=huber_delta)
    return loss, td.detach(), q_sa.detach()


def large_margin_loss(q: torch.Tensor, expert_actions: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's supervised loss (Hester et al. 2018, eq. 2), mean over the batch:
    max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E). Zero exactly when the expert's action leads every
    other by at least `margin`; its gradient pushes Q(s, a_E) up and the best rival down."""
    a_e = expert_actions.long().unsqueeze(1)
    bump = torch.full_like(q, float(margin)).scatter(1, a_e, 0.0)
    return ((q + bump).max(dim=1).values - q.gather(1, a_e).squeeze(1)).mean()


def softmax_label_loss(q: torch.Tensor, expert_actions: torch.Tensor, temperature: float) -> torch.Tensor:
    """Cross-entropy of softmax(Q / temperature) against the expert's action, mean over the batch: unlike the
    large margin, which pushes down one rival per row, it pushes down every rival in proportion to its share (a
    table of 75 actions has 74 rivals)."""
    return F.cross_entropy(q / float(temperature), expert_actions.long())


class UpdateStats(NamedTuple):
    loss: float
    td_abs_mean: float
    q_mean: float
    margin_loss: float = 0.0  # the large-margin loss on the demonstration rows (0 without demonstrations)


def make_optimizer(online: QNetwork, lr: float, adam_eps: float) -> torch.optim.Adam:
    """Adam over the online net. `fused`: one kernel for the whole parameter set instead of a loop
    of per-tensor ops (measured here: the Adam step went from ~3.1 ms to ~0.6 ms of a batch-32 update)."""
    return torch.optim.Adam(online.parameters(), lr=lr, eps=adam_eps, fused=True)


def gradient_step(online: QNetwork, target: QNetwork, optimizer: torch.optim.Optimizer, b: ReplaySamples, *,
                  double: bool, huber_delta: float, max_grad_norm: float,
                  advantage_learning: float = 0.0, demo: ReplaySamples | None = None, demo_margin: float = 0.0,
                  demo_weight: float = 0.0, label_weight: float = 0.0, label_temperature: float = 0.0) -> UpdateStats:
    """One update on one minibatch: (double) DQN target [advantage learning], Huber loss, gradient-norm clip, Adam step.
    With `demo` (a demonstration minibatch, DQfD): its rows join the TD minibatch, and `demo_weight` x
    `large_margin_loss` on them is added. With `label_weight` > 0 and a labelled minibatch (`b.labels`, a
    labelling controller's action at each of the agent's own states): `label_weight` x `large_margin_loss`
    (margin `demo_margin`) on its labelled rows is added instead, or with `label_temperature` > 0
    `softmax_label_loss` at that temperature."""
    if demo is not None and b.labels is not None:
        raise ValueError("gradient_step: demonstration rows and labelled rows in one update are not supported")
    n_demo = 0
    if demo is not None:
        n_demo = len(demo.actions)
        b = ReplaySamples(*(None if x is None else np.concatenate([x, y]) for x, y in zip(b, demo)))
    obs = torch.from_numpy(b.observations)
    telemetry = None if b.telemetry is None else torch.from_numpy(b.telemetry)
    q = online(obs, telemetry)  # one pass with its graph: the TD loss and the margin loss share it
    loss, td, q_sa = td_loss(
        online, target, obs, torch.from_numpy(b.actions), torch.from_numpy(b.rewards),
        torch.from_numpy(b.next_observations), torch.from_numpy(b.discounts),
        double=double, huber_delta=huber_delta, advantage_learning=advantage_learning, telemetry=telemetry,
        next_telemetry=None if b.next_telemetry is None else torch.from_numpy(b.next_telemetry), q=q,
    )
    margin = torch.zeros(())
    if n_demo:
        rows = slice(len(b.actions) - n_demo, None)
        margin = large_margin_loss(q[rows], torch.from_numpy(b.actions[rows]), demo_margin)
        loss = loss + demo_weight * margin
    elif label_weight > 0 and b.labels is not None and (rows := b.labels >= 0).any():
        q_l, a_l = q[torch.from_numpy(rows)], torch.from_numpy(b.labels[rows])
        margin = (softmax_label_loss(q_l, a_l, label_temperature) if label_temperature > 0
                  else large_margin_loss(q_l, a_l, demo_margin))
        loss = loss + label_weight * margin
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(online.parameters(), max_grad_norm)
    optimizer.step()
    return UpdateStats(float(loss.detach()), float(td.abs().mean()), float(q_sa.mean()), float(margin.detach()))


# ---------------------------------------------------------------------------------- 4. schedule
@dataclass(frozen=True)
class LinearSchedule:
    start: float
    end: float
    duration: int

    def __call__(self, step: int) -> float:
        if self.duration <= 0:
            return self.end
        frac = min(max(step / self.duration, 0.0), 1.0)
        return self.start + frac * (self.end - self.start)


@dataclass(frozen=True)
class PiecewiseSchedule:
    """A value that moves linearly between (step, value) points: the first value before the first point,
    the last after the last (a learning-rate decay or an exploration schedule inside one run, where the
    precision recipe once spent four runs; docs/TRAINING.md "Recipes")."""
    points: tuple[tuple[int, float], ...]

    def __call__(self, step: int) -> float:
        pts = self.points
        if step <= pts[0][0]:
            return pts[0][1]
        for (s0, v0), (s1, v1) in zip(pts, pts[1:]):
            if step < s1:
                return v0 + (step - s0) / (s1 - s0) * (v1 - v0)
            if step == s1:
                return v1
        return pts[-1][1]


# ------------------------------------------------------------------------------------ 5. policy
def as_network_input(obs: Any, net: QNetwork, batched: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """An env observation (or a batch: a stacked array, or a dict of stacked arrays) -> the network's
    (frames uint8, telemetry float32 or None) tensors, with a batch axis; ValueError on a wrong shape."""
    frames, tel = split_observation(obs)
    frames = np.ascontiguousarray(frames, dtype=np.uint8)
    want = tuple(net.kwargs["obs_shape"])
    got = frames.shape[1:] if batched else frames.shape
    if got != want:
        raise ValueError(f"observation shape {frames.shape} != policy input {'(B, *' + str(want) + ')' if batched else want}")
    if (tel is None) != (net.telemetry_dim == 0):
        raise ValueError(f"the policy takes {net.telemetry_dim} telemetry inputs; the observation has "
                         f"{'none' if tel is None else 'some'}")
    x = torch.from_numpy(frames if batched else frames[None])
    if tel is None:
        return x, None
    t = np.ascontiguousarray(tel, dtype=np.float32)
    if t.shape[-1] != net.telemetry_dim or not np.all(np.isfinite(t)):
        raise ValueError(f"telemetry {t.shape} must hold {net.telemetry_dim} finite values")
    return x, torch.from_numpy(t if batched else t[None])


class TorchPolicy:
    """Greedy policy around a QNetwork. `obs` is exactly one env observation (no batch axis)."""

    def __init__(self, net: QNetwork, meta: dict[str, Any] | None = None) -> None:
        self.net = net.eval()
        self.meta = meta or {}
        self.obs_shape = net.kwargs["obs_shape"]
        self.n_actions = net.n_actions

    @torch.no_grad()
    def q_values(self, obs: Any) -> np.ndarray:
        return self.net(*as_network_input(obs, self.net, batched=False))[0].numpy().astype(np.float32)

    @torch.inference_mode()
    def q_values_batch(self, obs: Any) -> np.ndarray:
        """(B, *obs_shape) uint8 observations (a dict of batches with telemetry) -> (B, n_actions) Q-values."""
        return self.net(*as_network_input(obs, self.net, batched=True)).numpy().astype(np.float32)

    def act(self, obs: np.ndarray) -> int:
        return int(np.argmax(self.q_values(obs)))


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], QNetwork]:
    """A `mavland train` checkpoint file and its online network, or one ValueError naming the file.

    Every way a file can fail to be a checkpoint ends here: unreadable, torn or truncated (the zip
    container), random bytes (the pickle), a foreign object, or weights that do not fit the
    network the checkpoint itself describes.
    """
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a torn or foreign file; the message says which
        why = f"{type(exc).__name__}: {one_line(exc, 200)}"
        raise ValueError(f"{path}: not a readable mavland checkpoint, corrupt or truncated? ({why})") from exc
    if not isinstance(ckpt, dict) or "net_kwargs" not in ckpt or "online" not in ckpt:
        raise ValueError(f"{path}: not a mavland checkpoint (missing 'net_kwargs' / 'online')")
    try:
        net = QNetwork(**ckpt["net_kwargs"])
        net.load_state_dict(ckpt["online"])
    except Exception as exc:  # wrong kwargs, shapes or keys; re-raised with the file name
        why = f"{type(exc).__name__}: {one_line(exc, 200)}"
        raise ValueError(f"{path}: the weights do not fit the checkpoint's network ({why})") from exc
    return ckpt, net


def load_checkpoint_policy(path: str | Path) -> TorchPolicy:
    """Greedy policy from a `mavland train` checkpoint (`checkpoint.pt`, `best.pt`, ...) or a run dir."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "final.pt", "checkpoint.pt"):
            if (path / name).exists():
                path = path / name
                break
        else:
            raise FileNotFoundError(f"{path}: no best.pt, final.pt or checkpoint.pt in this run directory")
    ckpt, net = read_checkpoint(path)
    meta = {k: ckpt.get(k) for k in ("config", "global_step", "seed", "git_sha", "train_wall_s") if k in ckpt}
    meta["checkpoint"] = str(path)
    return TorchPolicy(net, meta)
