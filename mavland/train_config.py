"""`mavland train` configuration: one flat, validated dataclass, loaded from TOML with `--set` overrides.

A TOML file holds the keys below at top level; the `[env]` table is passed through to the
environment's config (e.g. `[env] obs_size = 64`). `--set key=value` overrides any key
(`--set env.obs_size=84` for the env table); values are parsed as TOML literals, so
`--set double=false`, `--set lr=1e-4`, `--set env_preset="paper"` all work, and a bare word
is taken as a string. Unknown keys and bad values raise ValueError naming the key.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from mavkit.schema import check_fields, choice, integer, number, schedule
from mavkit.toml_io import read_toml, to_toml
from mavland.metrics import MAX_EPISODES
from mavland.resources import find
from mavland.seeds import SEED_BITS

__all__ = ["TrainConfig", "load_config", "parse_overrides", "config_to_toml"]

# No machine gives one process more cores than this; more threads only oversubscribe (and 100000
# hung torch.set_num_threads). A fixed bound, so a config valid on a big machine stays valid here.
MAX_TORCH_THREADS = 256
MAX_DEMO_EPISODES = 1000  # x up to 650 steps each in memory (a 48 px transition is ~2.3 kB)
# Keys earlier versions accepted, and what replaced them (a stale config fails with this, not silently).
RETIRED_KEYS = {
    "eval_seed": "periodic-eval, confirm and selection episodes come from mavland.seeds (disjoint per purpose); "
                 "remove the line",
}


@dataclass
class TrainConfig:
    # --- environment
    env_id: str = "mavland/Landing-v0"
    env_preset: str = "randomized"  # training starts; LandingEnvConfig preset
    # per-episode ranges of every randomization (mavland.train_distribution; a name in
    # configs/distributions/ or a path); "" = plain env_preset episodes. Its base must equal env_preset
    # (else training refuses to start, naming both).
    train_distribution: str = ""
    eval_preset: str = "randomized"  # preset of the periodic and final greedy evaluation
    # the periodic evals' and the final judge's episodes drawn from a distribution (as train_distribution;
    # its base must equal eval_preset); "" = plain eval_preset episodes. A robust card is picked on the
    # disturbances it must fly in, not on clean frames (docs/TRAINING.md).
    eval_distribution: str = ""
    env: dict[str, Any] = field(default_factory=dict)  # overrides of LandingEnvConfig fields (train and eval)
    obs_layout: str = "auto"  # "auto": read from the env; else one of agent.OBS_LAYOUTS
    # start from another run's network weights (a checkpoint path: best.pt, cand_*.pt, ...) instead of random
    # ones; the rest (optimiser, replay, epsilon schedule, step count) starts fresh. "" = from scratch.
    # The robust recipe fine-tunes the precision card this way (docs/TRAINING.md).
    init_from: str = ""
    # --- algorithm (paper's improved DQN = double + dueling; paper's baseline = both false)
    double: bool = True
    dueling: bool = True
    net_size: str = "small"
    n_step: int = integer(3, 1)  # the paper used 1-step returns
    gamma: float = number(0.99, 0.0, 1.0)
    reward_scale: float = number(0.1, 0.0, lo_open=True)  # rewards are multiplied by this before learning (not in logged returns)
    lr: float = number(2.5e-4, 0.0, 1.0, lo_open=True)  # Adam steps ~lr per update in every weight: above 1 it is no longer learning
    adam_eps: float = number(1.5e-4, 0.0, lo_open=True)
    batch_size: int = integer(32, 1)
    buffer_size: int = integer(100_000, 1)
    learning_starts: int = integer(5_000, 0)
    train_freq: int = integer(4, 1)  # env steps per gradient update
    gradient_steps: int = integer(1, 1)
    # run each update on a second thread while the env flies the next train_freq steps; the actor then acts one
    # update behind (mavland.updates; docs/TRAINING.md "A faster learner"); false: each update at its step
    overlap_updates: bool = False
    target_update: str = choice("hard", ("hard", "soft"))  # "hard": copy every target_update_interval env steps; "soft": Polyak tau
    target_update_interval: int = integer(2_000, 1)
    tau: float = number(0.005, 0.0, 1.0, lo_open=True)
    huber_delta: float = number(1.0, 0.0, lo_open=True)
    # advantage learning's alpha (Bellemare et al. 2016; agent.advantage_learning_target): lowers each
    # non-greedy action's target by alpha x its gap to the greedy one; 0 = the plain (double) DQN target
    advantage_learning: float = number(0.0, 0.0, 1.0, hi_open=True, note="(0 = off)")  # at 1 the gaps grow without bound
    # learning from demonstrations (DQfD, Hester et al. 2018; mavland.demonstrations): a registered quantised
    # controller flies `demo_episodes` episodes of the training distribution before the first update; every
    # update adds `demo_batch_size` of its transitions to the TD minibatch and `demo_weight` x the large-margin
    # loss max_a [Q(s, a) + demo_margin * (a != a_E)] - Q(s, a_E) on them. "" = off
    demo_controller: str = ""
    demo_episodes: int = 0
    demo_batch_size: int = 8
    demo_margin: float = number(0.05, 0.0, lo_open=True)  # scaled reward units (after reward_scale), like the Q-values
    demo_weight: float = number(1.0, 0.0)
    # labels on the agent's own states (DAgger's relabelling, as a margin): a registered quantised controller,
    # fed the training episode the agent flies, names its action at every step; every update adds
    # `label_weight` x the same large-margin loss (margin `demo_margin`) on the minibatch's rows, so the
    # states the policy itself reaches carry the controller's answer. "" = off; not with demo_controller
    label_controller: str = ""
    label_weight: float = number(1.0, 0.0, lo_open=True)
    # > 0: the labels' loss is the cross-entropy of softmax(Q / label_temperature) (scaled reward units) instead of
    # the large margin (every rival pushed down at once: many actions); 0 = the large-margin loss
    label_temperature: float = number(0.0, 0.0, note="(0 = the large-margin loss)")
    # DAgger's mixing: [[env step, probability], ...] that the label_controller's own action is flown at a step
    # instead of the agent's (the agent's states early on end too soon to show the later ones); [] = never
    label_act_schedule: list = schedule(0.0, 1.0)
    max_grad_norm: float = number(10.0, 0.0, lo_open=True)
    eps_start: float = number(1.0, 0.0, 1.0)
    eps_end: float = number(0.02, 0.0, 1.0)
    eps_decay_steps: int = integer(40_000, 0)
    # piecewise-linear schedules inside one run, [[env step, value], ...] with rising steps (agent.PiecewiseSchedule):
    # lr_schedule replaces lr, eps_schedule replaces eps_start / eps_end / eps_decay_steps; [] = those keys
    lr_schedule: list = schedule(0.0, 1.0, lo_open=True)
    eps_schedule: list = schedule(0.0, 1.0)
    # --- run length
    total_steps: int = integer(200_000, 1)
    max_train_minutes: float = number(0.0, 0.0, note="(0 = no limit)")  # 0 = no wall-clock limit
    # --- evaluation and checkpoints
    eval_interval: int = integer(10_000, 1)  # env steps between greedy evaluations
    eval_start: int = integer(0, 0)  # no periodic evaluation before this env step (nor before learning_starts)
    eval_episodes: int = integer(20, 1, MAX_EPISODES, note="(mavland.metrics.MAX_EPISODES)")
    final_eval_episodes: int = integer(100, 1, MAX_EPISODES, note="(mavland.metrics.MAX_EPISODES)")  # the best-checkpoint pick is judged on this many episodes
    final_candidates: int = integer(3, 1)  # best periodic checkpoints re-judged at the end
    early_stop_success: float = number(0.0, 0.0, 1.0)  # > 0: stop once a confirm eval (final_eval_episodes) reaches it
    checkpoint_interval: int = integer(10_000, 1)
    save_replay: bool = True  # persist the replay buffer with each checkpoint (for --resume)
    save_eval_snapshots: bool = False  # keep the weights of every periodic eval (snap_<step>.pt, ~1 MB) for curves
    log_interval: int = integer(1_000, 1)
    seed: int = integer(0, 0, 2**SEED_BITS - 1, note="(mavland.seeds)")
    torch_threads: int = integer(1, 1, MAX_TORCH_THREADS)  # 100000 threads hung torch.set_num_threads

    # the rules between keys (mavkit.schema): (key, other, why)
    CONFLICTS: ClassVar = (("label_controller", "demo_controller", "one margin loss per run"),)
    NEEDS: ClassVar = (("label_act_schedule", "label_controller", "the controller whose action is flown"),
                       ("demo_episodes", "demo_controller", "the controller that flies them"))

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Every key's type, then its range, then the rules between keys; ValueError naming the first bad key."""
        self._check_types()
        self._check_teachers()
        self._check_names_and_files()
        if self.buffer_size < 4 * (self.batch_size + 8):
            raise self._bad("buffer_size", f"must be >= {4 * (self.batch_size + 8)} for batch_size={self.batch_size}")

    def _bad(self, key: str, why: str) -> ValueError:
        return ValueError(f"config key {key!r} = {getattr(self, key)!r}: {why}")

    def _check_types(self) -> None:
        """Each key's type and range, as its field declares them (mavkit.schema)."""
        check_fields(self, lambda key, value, why: ValueError(f"config key {key!r} = {value!r}: {why}"))
        if not isinstance(self.env, dict):
            raise self._bad("env", "must be a table of LandingEnvConfig fields")

    def _check_teachers(self) -> None:
        bad = self._bad
        for key in ("demo_controller", "label_controller"):
            name = getattr(self, key)
            if name:
                from mavland.controller_registry import CONTROLLERS, is_quantised, is_sitl_only

                if name not in CONTROLLERS:
                    raise bad(key, f"not a registered controller ({', '.join(CONTROLLERS)})")
                if is_sitl_only(name) or not is_quantised(name):
                    raise bad(key, "needs an in-process controller that answers with the 9 action indices")
        if self.demo_controller:
            if not 1 <= self.demo_episodes <= MAX_DEMO_EPISODES:
                raise bad("demo_episodes", f"must be in 1..{MAX_DEMO_EPISODES} with a demo_controller")
            if not 1 <= self.demo_batch_size <= self.batch_size:
                raise bad("demo_batch_size", f"must be in 1..batch_size ({self.batch_size})")

    def _check_names_and_files(self) -> None:
        bad = self._bad
        from mavland.agent import NET_SIZES, OBS_LAYOUTS  # torch only when validating a train config

        if self.net_size not in NET_SIZES:
            raise bad("net_size", f"must be one of {sorted(NET_SIZES)}")
        if self.obs_layout != "auto" and self.obs_layout not in OBS_LAYOUTS:
            raise bad("obs_layout", f"must be 'auto' or one of {OBS_LAYOUTS}")
        if self.init_from and not Path(self.init_from).is_file():
            raise bad("init_from", "no such checkpoint file (a run's best.pt, cand_<step>.pt, final.pt or checkpoint.pt, "
                                  "or a policy card's .json)")
        for key in ("train_distribution", "eval_distribution"):
            if not getattr(self, key):
                continue
            from mavland.train_distribution import load_distribution

            if not self.env_id.startswith("mavland/"):
                raise bad(key, f"needs a mavland env, not env_id {self.env_id!r}")
            try:
                load_distribution(getattr(self, key))
            except ValueError as exc:  # DistributionError: names the file and the key inside it
                raise bad(key, str(exc)) from None
            # (its base preset must equal env_preset: checked where the env is built, train.make_env)

    def lr_at(self) -> Any:
        """The learning rate by env step: `lr_schedule`, else the constant `lr`."""
        from mavland.agent import PiecewiseSchedule

        return PiecewiseSchedule(tuple((s, v) for s, v in self.lr_schedule) or ((0, self.lr),))

    def epsilon_at(self) -> Any:
        """Epsilon by env step: `eps_schedule`, else eps_start -> eps_end linearly over eps_decay_steps."""
        from mavland.agent import LinearSchedule, PiecewiseSchedule

        if self.eps_schedule:
            return PiecewiseSchedule(tuple((s, v) for s, v in self.eps_schedule))
        return LinearSchedule(self.eps_start, self.eps_end, self.eps_decay_steps)

    def label_act_at(self) -> Any:
        """The probability the labelling controller flies a step, by env step (None: never)."""
        from mavland.agent import PiecewiseSchedule

        return PiecewiseSchedule(tuple((s, v) for s, v in self.label_act_schedule)) if self.label_act_schedule else None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def algorithm(self) -> str:
        return {(True, True): "ddqn_dueling", (True, False): "ddqn", (False, True): "dqn_dueling", (False, False): "dqn"}[
            (self.double, self.dueling)
        ]


def _parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw  # a bare word: a string


def parse_overrides(pairs: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"--set {pair!r}: expected key=value")
        key, raw = pair.split("=", 1)
        out[key.strip()] = _parse_value(raw.strip())
    return out


def _apply(base: dict[str, Any], updates: dict[str, Any], known: set[str]) -> None:
    for key, value in updates.items():
        if key.startswith("env.") or key == "env":
            if key == "env":
                if not isinstance(value, dict):
                    raise ValueError(f"config key 'env' = {value!r}: must be a table")
                base["env"].update(value)
            else:
                base["env"][key[4:]] = value
            continue
        if key in RETIRED_KEYS:
            raise ValueError(f"config key {key!r}: retired; {RETIRED_KEYS[key]}")
        if key not in known:
            raise ValueError(f"config key {key!r}: unknown; known keys: {', '.join(sorted(known))}")
        base[key] = value


MAX_BASE_DEPTH = 8  # the recipes' stage configs are at most three files deep (pure_rl -> ddqn_landing -> ddqn); deeper is a mistake


def _config_layers(path: Path) -> list[dict[str, Any]]:
    """A config file and the files it builds on (`base = "other.toml"`, relative to it), base first."""
    layers: list[dict[str, Any]] = []
    seen: list[Path] = []
    while True:
        if path.resolve() in seen:
            raise ValueError(f"config {path}: `base` chain comes back to itself ({' -> '.join(str(p) for p in seen)})")
        if len(seen) >= MAX_BASE_DEPTH:
            raise ValueError(f"config {path}: `base` chain deeper than {MAX_BASE_DEPTH} files")
        seen.append(path.resolve())
        data = dict(read_toml(path))  # mavsim.config: one TOML reader, one error per way it fails
        base = data.pop("base", None)
        layers.append(data)
        if base is None:
            return layers[::-1]
        if not isinstance(base, str) or not base:
            raise ValueError(f"config {path}: base = {base!r}: must be the path of another config TOML")
        path = path.parent / base


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | list[str] | None = None) -> TrainConfig:
    """Defaults <- the TOML file's `base` chain <- the TOML file <- overrides (a dict, or `key=value` strings)."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    values: dict[str, Any] = {}  # the defaults, validated once by TrainConfig(**values)
    for f in dataclasses.fields(TrainConfig):
        values[f.name] = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    if path is not None:
        for layer in _config_layers(find("configs", path)):  # a path, or a shipped config's name
            _apply(values, layer, known)  # base first, then each file that names it
    if isinstance(overrides, list):
        overrides = parse_overrides(overrides)
    _apply(values, overrides or {}, known)
    return TrainConfig(**values)


def config_to_toml(cfg: TrainConfig | dict[str, Any]) -> str:
    """The resolved config as TOML (config.toml, the card's stages): what `--resume` and `mavland card` read back."""
    return "# resolved mavland train config\n" + to_toml(cfg.to_dict() if isinstance(cfg, TrainConfig) else dict(cfg)) + "\n"
