"""What a training run keeps on disk and what `--resume` restores: the typed run state, the learner (networks,
optimiser, memories), and the files that hold them.

    TrainState   the counters and records of a run (declared once; checkpoint.pt "state" is its dict)
    Learner      online / target Q-networks, Adam, the replay buffer [and the demonstration buffer]
    RunFiles     the names inside a run directory
    save_checkpoint / restore_checkpoint   checkpoint.pt (+ replay/ chunks), atomically
    save_policy  a policy file (cand_*.pt, snap_*.pt, final.pt): the online weights and their lineage

Every file is written through `mavkit.atomic`: a kill leaves the old file or the new one.
"""

from __future__ import annotations

import logging
import random
import subprocess
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mavkit.atomic import atomic_write
from mavland.agent import QNetwork
from mavland.replay_buffer import ReplayBuffer

__all__ = ["TrainState", "Learner", "RunFiles", "save_checkpoint", "restore_checkpoint", "save_policy",
           "atomic_torch_save", "git_sha", "seed_everything"]

log = logging.getLogger(__name__)


@dataclass
class TrainState:
    """The counters and records of a run, beside its weights, optimiser, memories and RNGs."""

    global_step: int = 0  # env steps taken
    episodes: int = 0  # training episodes ended
    updates: int = 0  # gradient steps taken
    train_wall_s: float = 0.0  # wall seconds of every command of this run so far
    candidates: list[dict[str, Any]] = field(default_factory=list)  # {"step", "score", "path"}, best first
    recent_success: list[bool] = field(default_factory=list)  # the last 100 training episodes
    recent_return: list[float] = field(default_factory=list)
    stopped_early: bool = False  # early_stop_success was confirmed
    periodic_evals: int = 0  # how many periodic evals ran (each flies fresh seeds)
    confirms: int = 0  # how many early-stop confirmations ran
    eval_s_per_episode: float | None = None  # measured: what the final judge will cost
    init_sha256: str | None = None  # what the run started from (init_from), as it was then
    init_card: list[dict[str, Any]] | None = None  # that card's lineage, read at the start
    demonstrations: dict[str, Any] | None = None  # the demonstrator's episodes (demo_controller)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainState:
        """The state a checkpoint saved; keys it lacks take their defaults, keys no longer declared are dropped."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Learner:
    """What learns: the online network, its target copy and optimiser, and the memories it samples."""

    net_kwargs: dict[str, Any]
    online: QNetwork
    target: QNetwork
    optimizer: torch.optim.Optimizer
    buffer: ReplayBuffer
    demos: ReplayBuffer | None = None

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())

    def soft_update(self, tau: float) -> None:
        with torch.no_grad():
            for pt, po in zip(self.target.parameters(), self.online.parameters()):
                pt.lerp_(po, tau)

    def set_lr(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr


class RunFiles:
    """The files of a run directory (docs/TRAINING.md lists them)."""

    def __init__(self, run_dir: str | Path) -> None:
        self.dir = Path(run_dir)
        self.config = self.dir / "config.toml"
        self.checkpoint = self.dir / "checkpoint.pt"
        self.replay = self.dir / "replay"
        self.evals = self.dir / "evals.jsonl"

    def prepare(self, resume: bool) -> None:
        """Make the folder; refuse a resume without a checkpoint, and a fresh run over an existing one."""
        self.dir.mkdir(parents=True, exist_ok=True)
        if resume and not self.checkpoint.exists():
            raise FileNotFoundError(f"--resume: {self.checkpoint} does not exist")
        if not resume and self.checkpoint.exists():
            raise FileExistsError(f"{self.dir} already holds a run (checkpoint.pt); use --resume or another --run-dir")


def git_sha(short: bool = False) -> str:
    """The checkout's commit (`-dirty` with uncommitted changes); an installed wheel has none: `mavland <version>`
    (its site-packages may sit inside somebody else's repository, whose commit would be a lie)."""
    from mavland import __version__
    from mavland.resources import CHECKOUT

    if not (CHECKOUT / ".git").exists() or not (CHECKOUT / "pyproject.toml").is_file():
        return f"mavland {__version__}"
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=CHECKOUT, capture_output=True, text=True, timeout=5)
        sha = out.stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=CHECKOUT,
                               capture_output=True, text=True, timeout=5)
        if dirty.stdout.strip():
            sha += "-dirty"
        return sha[:12] if short else sha
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def atomic_torch_save(obj: Any, path: Path) -> None:
    atomic_write(path, lambda fh: torch.save(obj, fh))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def _set_rng_state(s: dict[str, Any]) -> None:
    random.setstate(s["python"])
    np.random.set_state(s["numpy"])
    torch.set_rng_state(s["torch"])


def save_checkpoint(files: RunFiles, learner: Learner, state: TrainState, cfg: Any, eps_rng: np.random.Generator,
                    saved_t: int) -> int:
    """checkpoint.pt (and, with save_replay, the replay slots written since slot `saved_t` as one chunk); returns
    the slot count now on disk (the next call's `saved_t`)."""
    if cfg.save_replay:  # only the slots written since the last checkpoint (ReplayBuffer.save_chunks)
        saved_t = learner.buffer.save_chunks(files.replay, saved_t)
    atomic_torch_save(
        {
            "online": learner.online.state_dict(), "target": learner.target.state_dict(),
            "optimizer": learner.optimizer.state_dict(), "net_kwargs": learner.net_kwargs, "config": cfg.to_dict(),
            "state": state.to_dict(), "rng": _rng_state(), "eps_rng": eps_rng.bit_generator.state,
            "replay_state": learner.buffer.state_dict() if cfg.save_replay else None,
            "global_step": state.global_step, "seed": cfg.seed, "git_sha": git_sha(), "train_wall_s": state.train_wall_s,
        },
        files.checkpoint,
    )
    if cfg.save_replay:
        learner.buffer.prune_chunks(files.replay)
    return saved_t


def restore_checkpoint(files: RunFiles, learner: Learner, eps_rng: np.random.Generator, lr_at: Any,
                       learning_starts: int) -> tuple[TrainState, int]:
    """Load checkpoint.pt into `learner` (weights in place, the replay buffer rebuilt from its chunks), the RNGs
    and `eps_rng`; returns the saved state and the replay slots on disk. The config's learning rate at the saved
    step wins over the saved one (a resume may override the schedule)."""
    ck = torch.load(files.checkpoint, map_location="cpu", weights_only=False)
    learner.online.load_state_dict(ck["online"])
    learner.target.load_state_dict(ck["target"])
    learner.optimizer.load_state_dict(ck["optimizer"])
    state = TrainState.from_dict(ck["state"])
    learner.set_lr(lr_at(state.global_step))
    _set_rng_state(ck["rng"])
    eps_rng.bit_generator.state = ck["eps_rng"]
    saved_t = 0
    if ck.get("replay_state") is not None:
        learner.buffer = ReplayBuffer.load_chunks(files.replay, ck["replay_state"])
        learner.buffer.end_episode()
        saved_t = learner.buffer.t
    else:
        log.warning("resume without a saved replay buffer: refilling %d random-free steps", learning_starts)
    log.info("resumed %s at step %d (%d episodes)", files.dir, state.global_step, state.episodes)
    return state, saved_t


def save_policy(path: Path, learner: Learner, state: TrainState, cfg: Any, lineage: dict[str, Any] | None,
                extra: dict[str, Any] | None = None) -> None:
    """The online weights with what made them (`mavland.agent.load_checkpoint_policy` reads it)."""
    atomic_torch_save(
        {"online": learner.online.state_dict(), "net_kwargs": learner.net_kwargs, "config": cfg.to_dict(),
         "seed": cfg.seed, "global_step": state.global_step, "git_sha": git_sha(), "train_wall_s": state.train_wall_s,
         "init_card": state.init_card, "init_sha256": state.init_sha256, "updates": state.updates,
         "episodes": state.episodes, "lineage": lineage or {}, **(extra or {})},
        path,
    )
