"""Preallocated uint8 replay buffer that stores every camera frame once.

An observation is a stack of the last `frame_stack` = K frames along axis 0, oldest first: shape
`(K, *rest)` (e.g. grey (4, 64, 64)) or with the frames' channels folded into axis 0, `(K*C, H, W)`
(mavland's layout, e.g. RGB (12, 84, 84): frame k is obs[k*C:(k+1)*C]). Either way one frame is
`obs_shape[0] // K` consecutive entries of axis 0, and consecutive observations of one episode
share K-1 frames. Storing
`(obs, next_obs)` per transition would keep each frame 2K times; this buffer keeps it once.

Layout: one ring of `capacity` slots. Slot `i` holds one frame and, if the step taken from
the observation whose newest frame is slot `i` has been recorded, that step's action, reward,
`terminated` and `truncated`. An episode occupies consecutive slots:

    [K-1 prefix frames of the reset obs] [newest frame of obs_0] [of obs_1] ... [of obs_T]

so the observation whose newest frame is slot `j` is `frames[j-K+1 .. j]`, always inside its
own episode (the prefix makes the very first stack exact whatever padding the env uses at
reset), and the next observation is `frames[j-K+2 .. j+1]`. The last slot of an episode (the
final `next_obs`, terminal or truncated) is never a transition start.

Memory per transition: one frame (`prod(frame_shape)` bytes) + 8 (action int64) + 4 (reward
float32) + 3 (flags) bytes, plus `K` extra slots per episode (the K-1 prefix frames and the
final frame). `bytes_per_slot` gives the exact number; `nbytes` the whole buffer. With 64x64
grey frames that is 4111 B per transition against 32768 B for `(obs, next_obs)` pairs.

Telemetry (`telemetry_dim` > 0, for `mavland.observation` dict observations): one float32 vector
per slot, the telemetry of the observation whose newest frame is that slot; `add` then takes the
dict observations and samples carry `telemetry` / `next_telemetry` (None without).

Spaced frames (`frame_interval` = m > 1, for `mavland.observation.ObservationSpec.frame_interval`): the stack's
frames are m decisions apart, so the observation whose newest frame is slot `j` is `frames[j-(K-1)m, ..., j-m, j]`
and an episode starts with (K-1)m prefix frames; every frame is still stored once. `add` checks each new stack
against the one the slots give back.

Held frames (`hold_frame=True`, for `mavland.observation.ObservationSpec.hold_below_m`): the oldest
stack position may hold an earlier frame of the episode than `j-K+1`. One int64 per slot records the
absolute slot of the frame in that position (found by content when `add` is called: the next stack's
oldest is either the normal shift or the current stack's oldest), and a draw whose held frame the ring
has overwritten is skipped.

Labels (`labelled=True`, for the trainer's `label_controller`): one int8 per slot, a labelling
controller's action at the observation whose newest frame is that slot (-1 = none), given to `add(...,
label=)`; samples carry `labels` (None without). The action taken stays the one `add` records.

Samples are `ReplaySamples` NamedTuples of numpy arrays; n-step returns are folded in at
sample time (`n_step`, `gamma`), truncated early at episode ends and at the newest stored
frame, and `discounts` carries the matching `gamma ** k` per sample (0 where terminated).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mavkit.atomic import atomic_write

__all__ = ["ReplayBuffer", "ReplaySamples"]


class ReplaySamples(NamedTuple):
    observations: np.ndarray  # (B, *obs_shape) uint8
    actions: np.ndarray  # (B,) int64
    rewards: np.ndarray  # (B,) float32, n-step discounted sum
    next_observations: np.ndarray  # (B, *obs_shape) uint8, the bootstrap state
    discounts: np.ndarray  # (B,) float32, gamma**k, or 0 where the episode terminated
    n_steps: np.ndarray  # (B,) int64, steps folded in (1..n_step)
    indices: np.ndarray  # (B,) int64, absolute slot indices (for debugging)
    telemetry: np.ndarray | None = None  # (B, telemetry_dim) float32, or None (camera-only observations)
    next_telemetry: np.ndarray | None = None
    labels: np.ndarray | None = None  # (B,) int64: a labelling controller's action at the state, -1 = none (labelled buffers)


def physical_memory_bytes() -> int | None:
    """This machine's physical memory (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows) or no such name
        return None


class ReplayBuffer:
    """Circular frame buffer (see module docstring).

    `add(obs, next_obs, action, reward, terminated, truncated)` is SB3-like: the buffer starts a
    new episode by itself after an episode ended (or on the first call) and otherwise checks
    that the env really shifts its frame stack (`obs[:-1] == previous obs[1:]`), raising
    ValueError if it does not, since frames could not then be shared.
    """

    _ARRAYS = ("frames", "actions", "rewards", "terminated", "truncated", "is_step")

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        *,
        frame_stack: int | None = None,
        n_step: int = 1,
        gamma: float = 0.99,
        check_stack: bool = True,
        seed: int | None = None,
        telemetry_dim: int = 0,
        hold_frame: bool = False,
        labelled: bool = False,
        frame_interval: int = 1,
    ) -> None:
        obs_shape = tuple(int(s) for s in obs_shape)
        k = obs_shape[0] if frame_stack is None else frame_stack
        if len(obs_shape) < 2 or not isinstance(k, (int, np.integer)) or k < 1 or obs_shape[0] % k:
            raise ValueError(
                f"obs_shape={obs_shape}, frame_stack={frame_stack!r}: need axis 0 of the observation to hold "
                "frame_stack >= 1 frames of equal size"
            )
        k = int(k)
        if not isinstance(n_step, (int, np.integer)) or n_step < 1:
            raise ValueError(f"n_step={n_step!r}: must be an integer >= 1")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"gamma={gamma!r}: must be in [0, 1]")
        if isinstance(telemetry_dim, bool) or not isinstance(telemetry_dim, (int, np.integer)) or not 0 <= telemetry_dim <= 64:
            raise ValueError(f"telemetry_dim={telemetry_dim!r}: must be an integer in 0..64")
        self.telemetry_dim = int(telemetry_dim)
        self.hold_frame = bool(hold_frame)
        if self.hold_frame and k < 2:
            raise ValueError("hold_frame needs frame_stack >= 2 (the oldest position holds, the newest moves on)")
        if isinstance(frame_interval, bool) or not isinstance(frame_interval, (int, np.integer)) or not 1 <= frame_interval <= 16:
            raise ValueError(f"frame_interval={frame_interval!r}: must be an integer in 1..16")
        if frame_interval > 1 and self.hold_frame:
            raise ValueError("frame_interval > 1 and hold_frame: choose one (a held frame stands in the plain stack's oldest)")
        self.frame_interval = int(frame_interval)
        self.span = (k - 1) * self.frame_interval  # slots from the oldest stacked frame to the newest
        if not isinstance(capacity, (int, np.integer)) or capacity < 4 * (k * self.frame_interval + 1):
            raise ValueError(f"capacity={capacity!r}: must be an integer >= {4 * (k * self.frame_interval + 1)} slots")
        self.labelled = bool(labelled)  # one int8 per step: a labelling controller's action there (-1 = none)
        self._arrays = (self._ARRAYS + (("telemetry",) if self.telemetry_dim else ()) + (("oldest",) if self.hold_frame else ())
                        + (("labels",) if self.labelled else ()))
        self.capacity = int(capacity)
        self.obs_shape = obs_shape
        self.frame_stack = k
        self.frame_shape = (obs_shape[0] // k, *obs_shape[1:]) if obs_shape[0] != k else obs_shape[1:]
        self._stacked_shape = (k, *self.frame_shape)
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        self.check_stack = check_stack
        self.rng = np.random.default_rng(seed)
        need, have = self.capacity * self.bytes_per_slot, physical_memory_bytes()
        if have is not None and need > have:  # refuse now rather than a MemoryError or the OOM killer later
            raise ValueError(
                f"capacity={self.capacity}: the buffer needs {need / 2**30:.1f} GiB ({self.bytes_per_slot} B per slot) "
                f"but this machine has {have / 2**30:.1f} GiB of memory"
            )
        self.frames = np.zeros((self.capacity, *self.frame_shape), dtype=np.uint8)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=bool)
        self.truncated = np.zeros(self.capacity, dtype=bool)
        self.is_step = np.zeros(self.capacity, dtype=bool)
        if self.telemetry_dim:
            self.telemetry = np.zeros((self.capacity, self.telemetry_dim), dtype=np.float32)
        if self.hold_frame:  # absolute slot of the frame in the oldest stack position of the obs newest here
            self.oldest = np.zeros(self.capacity, dtype=np.int64)
        if self.labelled:
            self.labels = np.full(self.capacity, -1, dtype=np.int8)
        self.t = 0  # absolute number of slots written; the next write goes to t % capacity
        self.num_transitions = 0  # total steps ever added
        self._episode_open = False  # True while slot t-1 is the pending newest frame of an episode

    # ------------------------------------------------------------------ sizes
    @property
    def bytes_per_slot(self) -> int:
        return int(np.prod(self.frame_shape)) + 8 + 4 + 3 + 4 * self.telemetry_dim + 8 * self.hold_frame + self.labelled

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, a).nbytes for a in self._arrays)

    def __len__(self) -> int:
        """Number of transitions that can currently be sampled."""
        lo = max(0, self.t - self.capacity) + self.span
        if self.t - lo <= 0:
            return 0
        idx = np.arange(lo, self.t) % self.capacity
        return int(self.is_step[idx].sum())

    # ------------------------------------------------------------------ write
    def _write_frame(self, frame: np.ndarray, telemetry: np.ndarray | None = None) -> None:
        i = self.t % self.capacity
        self.frames[i] = frame
        if self.telemetry_dim:
            self.telemetry[i] = telemetry
        self.is_step[i] = False
        self.terminated[i] = False
        self.truncated[i] = False
        if self.hold_frame:
            self.oldest[i] = self.t - self.span  # the normal shift; add() overrides a held one
        if self.labelled:
            self.labels[i] = -1
        self.t += 1

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: int,
        reward: float,
        terminated: bool,
        truncated: bool,
        label: int = -1,
    ) -> None:
        if label != -1 and not (self.labelled and 0 <= label < 128):
            raise ValueError(f"label={label!r}: only a labelled buffer stores labels, each an action index 0..127 or -1")
        tel = next_tel = None
        if self.telemetry_dim:
            if not (isinstance(obs, dict) and isinstance(next_obs, dict)):
                raise ValueError("this buffer stores telemetry: obs and next_obs must be {'frames', 'telemetry'} dicts")
            obs, tel = obs["frames"], np.asarray(obs["telemetry"], dtype=np.float32)
            next_obs, next_tel = next_obs["frames"], np.asarray(next_obs["telemetry"], dtype=np.float32)
            for name, v in (("obs", tel), ("next_obs", next_tel)):
                if v.shape != (self.telemetry_dim,):
                    raise ValueError(f"{name} telemetry shape {v.shape} != ({self.telemetry_dim},)")
        elif isinstance(obs, dict) or isinstance(next_obs, dict):
            raise ValueError("dict observation given to a buffer built with telemetry_dim=0")
        obs = np.asarray(obs)
        next_obs = np.asarray(next_obs)
        for name, o in (("obs", obs), ("next_obs", next_obs)):
            if o.shape != self.obs_shape:
                raise ValueError(f"{name} shape {o.shape} != buffer obs_shape {self.obs_shape}")
            if o.dtype != np.uint8:
                raise ValueError(f"{name} dtype {o.dtype}: this buffer stores uint8 frames only")
        k = self.frame_stack
        obs = obs.reshape(self._stacked_shape)
        next_obs = next_obs.reshape(self._stacked_shape)
        if self.hold_frame:
            held = self._check_held_shift(obs, next_obs)
        elif self.check_stack and k > 1 and self.frame_interval == 1 and not np.array_equal(next_obs[:-1], obs[1:]):
            raise ValueError(
                "next_obs[:-1] != obs[1:]: the env does not shift its frame stack by one frame per step, "
                "so frames cannot be stored once; use frame_stack=1 observations or a shifting stack"
            )
        if not self._episode_open:
            for o in range(self.span + 1):  # frame o // m at every slot of its interval (a reset stack is one frame)
                self._write_frame(obs[o // self.frame_interval], tel)
            self._episode_open = True
        elif self.check_stack and not np.array_equal(obs[-1], self.frames[(self.t - 1) % self.capacity]):
            raise ValueError(
                "obs does not continue the previous next_obs: call add() with consecutive steps of one "
                "episode, and end episodes with terminated or truncated"
            )
        i = (self.t - 1) % self.capacity
        self.actions[i] = int(action)
        self.rewards[i] = float(reward)
        self.terminated[i] = bool(terminated)
        self.truncated[i] = bool(truncated)
        self.is_step[i] = True
        if self.labelled:
            self.labels[i] = int(label)
        self._write_frame(next_obs[-1], next_tel)
        if self.hold_frame and held:
            self.oldest[(self.t - 1) % self.capacity] = self.oldest[i]
        if self.check_stack and self.frame_interval > 1 and not np.array_equal(
                self._stack(np.array([self.t - 1]))[0].reshape(self._stacked_shape), next_obs):
            raise ValueError(f"next_obs is not the stack of frames {self.frame_interval} steps apart that the stored "
                             "frames give: the env's frame_interval differs from this buffer's, or a step was skipped")
        self.num_transitions += 1
        if terminated or truncated:
            self._episode_open = False

    def _check_held_shift(self, obs: np.ndarray, next_obs: np.ndarray) -> bool:
        """True when next_obs's oldest position holds obs's oldest frame, False when it is the normal shift
        (obs[1]); ValueError when the stacks do not continue each other either way."""
        if not np.array_equal(next_obs[1:-1], obs[2:]):
            raise ValueError("next_obs[1:-1] != obs[2:]: the env does not shift its frame stack by one frame per step")
        if np.array_equal(next_obs[0], obs[1]):
            return False
        if np.array_equal(next_obs[0], obs[0]):
            return True
        raise ValueError("next_obs's oldest frame is neither obs's oldest (held) nor its second (shifted)")

    def end_episode(self) -> None:
        """Cut the open episode (e.g. after --resume): its stored steps stay valid, since each one's
        bootstrap frame is stored; the next add() starts a new episode."""
        self._episode_open = False

    # ----------------------------------------------------------------- sample
    def _stack(self, newest: np.ndarray) -> np.ndarray:
        """(B,) absolute newest-frame indices -> (B, *obs_shape) uint8."""
        offs = np.arange(-self.frame_stack + 1, 1) * self.frame_interval
        idx = newest[:, None] + offs[None, :]
        if self.hold_frame:
            idx[:, 0] = self.oldest[newest % self.capacity]
        return self.frames[idx % self.capacity].reshape(newest.shape[0], *self.obs_shape)

    def _draw(self, batch_size: int) -> np.ndarray:
        lo = max(0, self.t - self.capacity) + self.span
        hi = self.t - 1  # exclusive: slot t-1 is never a complete step
        if hi <= lo or len(self) == 0:
            raise ValueError("replay buffer holds no complete transition yet")
        out = np.empty(batch_size, dtype=np.int64)
        n, idle = 0, 0
        while n < batch_size:
            cand = self.rng.integers(lo, hi, size=2 * (batch_size - n) + 8)
            cand = cand[self._usable(cand)]
            take = min(batch_size - n, cand.size)
            out[n : n + take] = cand[:take]
            n += take
            idle = 0 if take else idle + 1
            if idle == 32:  # rejection finds (almost) nothing: draw from the usable slots themselves, if any
                pool = np.arange(lo, hi)
                pool = pool[self._usable(pool)]
                if pool.size == 0:
                    raise ValueError("replay buffer holds no transition whose held frame is still stored")
                out[n:] = self.rng.choice(pool, size=batch_size - n)
                break
        return out

    def _usable(self, cand: np.ndarray) -> np.ndarray:
        """Mask of the absolute slots that start a stored step (and whose held frame the ring still has)."""
        ok = self.is_step[cand % self.capacity]
        if self.hold_frame:
            ok &= self.oldest[cand % self.capacity] >= self.t - self.capacity
        return ok

    def sample(self, batch_size: int) -> ReplaySamples:
        a = self._draw(int(batch_size))
        cap = self.capacity
        rewards = np.zeros(a.size, dtype=np.float32)
        disc = np.ones(a.size, dtype=np.float32)
        steps = np.zeros(a.size, dtype=np.int64)
        alive = np.ones(a.size, dtype=bool)  # still folding steps in
        cur = a.copy()
        for _k in range(self.n_step):
            j = cur % cap
            ok = alive & self.is_step[j]
            rewards[ok] += disc[ok] * self.rewards[j[ok]]
            disc[ok] *= self.gamma
            steps[ok] += 1
            cur[ok] += 1
            term = ok & self.terminated[j]
            disc[term] = 0.0
            alive = ok & ~self.terminated[j] & ~self.truncated[j]
        return ReplaySamples(
            observations=self._stack(a),
            actions=self.actions[a % cap].copy(),
            rewards=rewards,
            next_observations=self._stack(cur),
            discounts=disc,
            n_steps=steps,
            indices=a,
            telemetry=self.telemetry[a % cap] if self.telemetry_dim else None,
            next_telemetry=self.telemetry[cur % cap] if self.telemetry_dim else None,
            labels=self.labels[a % cap].astype(np.int64) if self.labelled else None,
        )

    # ------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        return {
            "capacity": self.capacity,
            "obs_shape": list(self.obs_shape),
            "frame_stack": self.frame_stack,
            "n_step": self.n_step,
            "gamma": self.gamma,
            "telemetry_dim": self.telemetry_dim,
            "hold_frame": self.hold_frame,
            "labelled": self.labelled,
            "frame_interval": self.frame_interval,
            "t": self.t,
            "num_transitions": self.num_transitions,
            "episode_open": self._episode_open,
            "rng": self.rng.bit_generator.state,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write the used part of the buffer to `path` (.npz) atomically (`mavkit.atomic`)."""
        path = Path(path)
        used = min(self.t, self.capacity)
        atomic_write(path, lambda fh: np.savez(fh, meta=np.array(json.dumps(self.state_dict())),
                                               **{name: getattr(self, name)[:used] for name in self._arrays}))

    # Incremental persistence: a directory of chunk files, each holding the slots written since the
    # previous save, so a checkpoint writes ~interval slots instead of the whole buffer (a full
    # 100k-slot save of 64 px frames is 411 MB). The buffer's counters live with the caller's
    # checkpoint (`state_dict()`); `load_chunks` rebuilds the buffer as it was at that state.
    _CHUNK = "chunk_{:014d}_{:014d}.npz"

    def save_chunks(self, directory: str | os.PathLike, since_t: int) -> int:
        """Write slots [since_t - 1, t) (the slot before since_t again: it was the open newest frame
        and has since got its step) as one chunk, atomically. Returns this save's t (the next call's
        since_t). Call `prune_chunks` once the checkpoint that refers to this state is on disk."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        lo, hi = max(0, since_t - 1, self.t - self.capacity), self.t
        if hi > lo:
            idx = np.arange(lo, hi) % self.capacity
            path = directory / self._CHUNK.format(lo, hi)
            atomic_write(path, lambda fh: np.savez(fh, **{name: getattr(self, name)[idx] for name in self._arrays}))
        return self.t

    def prune_chunks(self, directory: str | os.PathLike) -> None:
        """Delete the chunks this state no longer needs: slots the ring has overwritten, and chunks
        from after this state (a save whose checkpoint never landed)."""
        for old in Path(directory).glob("chunk_*.npz"):
            _, _a, b = old.stem.split("_")
            if int(b) <= self.t - self.capacity or int(b) > self.t:
                old.unlink(missing_ok=True)

    @classmethod
    def load_chunks(cls, directory: str | os.PathLike, state: dict, check_stack: bool = True) -> ReplayBuffer:
        """The buffer described by `state` (a `state_dict()`), from the chunks of `save_chunks`. Chunks
        that end after state["t"] (written by a save whose checkpoint never landed) are ignored;
        a missing slot range raises ValueError."""
        buf = cls(state["capacity"], tuple(state["obs_shape"]), frame_stack=state["frame_stack"], n_step=state["n_step"],
                  gamma=state["gamma"], check_stack=check_stack, telemetry_dim=int(state.get("telemetry_dim", 0)),
                  hold_frame=bool(state.get("hold_frame", False)), labelled=bool(state.get("labelled", False)),
                  frame_interval=int(state.get("frame_interval", 1)))
        t = int(state["t"])
        chunks = []
        for p in Path(directory).glob("chunk_*.npz"):
            _, a, b = p.stem.split("_")
            if int(b) <= t:
                chunks.append((int(a), int(b), p))
        covered = max(0, t - buf.capacity)
        for a, b, p in sorted(chunks):
            if b <= covered:
                continue
            if a > covered:
                raise ValueError(f"{directory}: replay slots {covered}..{a - 1} are missing (chunk files deleted?)")
            with np.load(p, allow_pickle=False) as z:
                idx = np.arange(a, b) % buf.capacity
                for name in buf._arrays:
                    getattr(buf, name)[idx] = z[name]
            covered = b
        if covered < t:
            raise ValueError(f"{directory}: replay slots {covered}..{t - 1} are missing (chunk files deleted?)")
        buf.t = t
        buf.num_transitions = int(state["num_transitions"])
        buf._episode_open = bool(state["episode_open"])
        buf.rng.bit_generator.state = state["rng"]
        return buf

    @classmethod
    def load(cls, path: str | os.PathLike, check_stack: bool = True) -> ReplayBuffer:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            buf = cls(meta["capacity"], tuple(meta["obs_shape"]), frame_stack=meta["frame_stack"], n_step=meta["n_step"],
                      gamma=meta["gamma"], check_stack=check_stack, telemetry_dim=int(meta.get("telemetry_dim", 0)),
                      hold_frame=bool(meta.get("hold_frame", False)), labelled=bool(meta.get("labelled", False)),
                      frame_interval=int(meta.get("frame_interval", 1)))
            for name in buf._arrays:
                arr = z[name]
                getattr(buf, name)[: arr.shape[0]] = arr
        buf.t = int(meta["t"])
        buf.num_transitions = int(meta["num_transitions"])
        buf._episode_open = bool(meta["episode_open"])
        buf.rng.bit_generator.state = meta["rng"]
        return buf
