"""Typed configs of a PPO run. Unknown keys are errors; values are validated in ``__post_init__``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hyperpolicy.envs.locomotion.tasks import LocomotionConfig, make_task_config
from hyperpolicy.utils.config import check_dict_types, check_field_types
from hyperpolicy.utils.config import config_from_dict as from_dict


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (MetaMorph's reference run, Gupta et al., 2022; KL stop: thesis Table A.1).
    Defaults are sized for the 2-core ``cpu`` preset."""

    total_steps: int = 200_000
    """Environment steps (all envs together, of every rank under torchrun) to train for."""
    num_envs: int = 16
    """Parallel environments in the batched env (of each rank under torchrun)."""
    rollout_steps: int = 128
    """Steps per env per iteration (reference: 32 envs x 2560)."""
    epochs: int = 8
    """Passes over each rollout buffer."""
    minibatch_size: int = 512
    """Samples per gradient step (reference 5120)."""
    lr: float = 3e-4
    """Adam learning rate (peak, after warm-up)."""
    adam_eps: float = 1e-5
    """Adam's epsilon."""
    warmup_iters: int = 3
    """Linear LR warm-up iterations, then cosine decay to 0 (``cosine``)."""
    cosine: bool = True
    """Cosine decay of the learning rate to 0 after the warm-up (off: constant)."""
    clip: float = 0.2
    """Surrogate clip range."""
    value_clip: float | None = 0.2
    """Clipped value loss range (None: plain MSE)."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus (0 in the reference)."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    target_kl: float | None = None
    """KL early stopping: stop the iteration's update when approx KL before a minibatch exceeds it
    (MetaMorph*: 0.05 flat, 0.03 other tasks)."""
    balanced_sampling: bool = True
    """After ``balance_warmup_iters``, sample robots with probability proportional to 1/EMA(episode length)."""
    balance_warmup_iters: int = 30
    """Iterations of uniform robot sampling before balanced sampling starts."""
    ema_alpha: float = 0.1
    """Smoothing of the per-robot episode-length EMA used by balanced sampling."""
    normalize_obs: bool = True
    """Normalise proprioceptive observations by running mean and std (saved with the run)."""
    normalize_reward: bool = True
    """Divide rewards by the running std of the discounted return (clip +-10)."""
    num_workers: int | None = None
    """Env worker processes (None: the batched env's measured default)."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (the last iteration is always saved)."""
    eval_every: int = 0
    """Iterations between deterministic evaluations on the training robots (TensorBoard eval/); 0: off."""
    keep_checkpoints: int = 3
    """Checkpoints kept on disk (older ones are deleted; the last is always kept)."""
    critic_warmup_iters: int = 0
    """First iterations that update only the value function: a warm-started actor (``TrainConfig.init_weights``,
    ``hyperpolicy adapt``) keeps its weights while the fresh critic learns its returns."""
    compile: bool = False
    """``torch.compile`` the update's forward pass (``policy.evaluate``): about 46 s of compilation, then
    1.4-1.6x faster updates for the cpu Transformers (docs/design.md); for long runs only."""

    def __post_init__(self):
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        for f in ("total_steps", "num_envs", "rollout_steps", "epochs", "minibatch_size", "checkpoint_every"):
            if getattr(self, f) <= 0:
                raise ValueError(f"PPOConfig.{f} must be positive, got {getattr(self, f)}")
        if not (0 < self.gamma <= 1 and 0 <= self.lam <= 1 and self.clip > 0 and self.lr > 0):
            raise ValueError("PPOConfig: need 0 < gamma <= 1, 0 <= lam <= 1, clip > 0, lr > 0")
        if self.critic_warmup_iters < 0:
            raise ValueError(f"PPOConfig.critic_warmup_iters must be >= 0, got {self.critic_warmup_iters}")
        if self.target_kl is not None and self.target_kl <= 0:
            raise ValueError(f"PPOConfig.target_kl must be positive or None, got {self.target_kl}")

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def num_iterations(self) -> int:
        return self.iterations(1)

    def iterations(self, world: int = 1) -> int:
        """Iterations of the ``total_steps`` budget when ``world`` ranks each collect ``batch_size`` steps."""
        return max(1, self.total_steps // (self.batch_size * world))


def thesis_ppo(task: str) -> PPOConfig:
    """The thesis-scale PPO run for ``task`` (MetaMorph, Gupta et al., 2022; KL stop: thesis Table A.1):
    32 envs x 2560 steps per iteration, 8 epochs, minibatch 5120, KL stop 0.05 (flat) / 0.03 (others),
    100M steps (flat, incline, exploration) or 200M (variable_terrain, obstacles). Meant for GPU
    machines; use with ``--preset thesis`` (d 128, 5 layers, 2 heads, feed-forward 1024)."""
    long = task in ("variable_terrain", "obstacles")
    return PPOConfig(total_steps=200_000_000 if long else 100_000_000, num_envs=32, rollout_steps=2560, epochs=8,
                     minibatch_size=5120, warmup_iters=5, target_kl=0.05 if task == "flat" else 0.03,
                     checkpoint_every=25)


def cpu_ppo(task: str) -> PPOConfig:
    """The default run sized for a 2-core CPU (about 300 env steps/s for the ``cpu`` Transformer)."""
    return PPOConfig(target_kl=0.05 if task == "flat" else 0.03, epochs=4)


PPO_PRESETS = {"cpu": cpu_ppo, "thesis": thesis_ppo}


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a PPO run; saved as ``RUN/config.json``."""

    policy: str
    """Registered policy name (mlp, multi_robot_mlp, metamorph, metamorph_star, modumorph, hyperdistill)."""
    task: str
    """Registered locomotion task (with ``task_overrides``, the run's typed ``task_config``)."""
    robots: tuple[str, ...]
    """Robot MJCF files of the training pool."""
    seed: int = 0
    """Seed of the policy init, the env resets and the action noise."""
    preset: str = "cpu"
    """Model size preset of the policy family (thesis | cpu)."""
    policy_overrides: dict[str, Any] = field(default_factory=dict)
    """Policy config fields on top of the preset (e.g. {"fa": true, "hn": false})."""
    task_overrides: dict[str, Any] = field(default_factory=dict)
    """Task config fields (e.g. {"episode_length": 500})."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters (a PPO preset + overrides)."""
    init_weights: str | None = None
    """A safetensors file a new run starts from: policy tensors (a subset of its state dict, e.g. the actor)
    and optionally the observation normaliser (``obs/mean`` ...); ``hyperpolicy adapt`` writes one from a
    generated specialist. None: a fresh initialisation."""

    def __post_init__(self):
        if not self.robots:
            raise ValueError("TrainConfig.robots: the training pool is empty")
        object.__setattr__(self, "robots", tuple(str(r) for r in self.robots))
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        make_task_config(self.task, self.task_overrides)  # checked here: an unknown task or key is an error now

    @property
    def task_config(self) -> LocomotionConfig:
        """The run's typed task config, from the two fields that ``config.json`` stores (``task`` +
        ``task_overrides``); the env, the context bounds and the evaluations take this object, not the name.
        (A property, not a cached attribute: the instance's ``__dict__`` holds the fields only, so
        ``TrainConfig(**cfg.__dict__)`` stays a copy.)"""
        return make_task_config(self.task, self.task_overrides)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], what: str | None = None) -> TrainConfig:
        """``what`` (the file, say): checked field types first, a wrong one named "{what}: [ppo: ]field 'f' must
        be ..."."""
        d = dict(d)
        if what is not None:
            check_dict_types(cls, d, what)
            if isinstance(d.get("ppo"), dict):
                check_dict_types(PPOConfig, d["ppo"], f"{what}: ppo")
        if "ppo" in d:
            if not isinstance(d["ppo"], dict):
                raise ValueError(f"{what or cls.__name__}: field 'ppo' must be an object, got {d['ppo']!r}")
            d["ppo"] = from_dict(PPOConfig, d["ppo"], f"{what}: ppo" if what else None)
        return from_dict(cls, d, what)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        try:
            d = json.loads(Path(path).read_text())
            d.pop("policy_config", None)  # derived (preset + overrides + env dims), stored for reference
            d.pop("kind", None)  # which trainer wrote the run (hyperpolicy.runs.layout)
            return cls.from_dict(d)
        except (OSError, json.JSONDecodeError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: invalid run config: {e}") from e
