"""Locomotion tasks: typed configs, reward terms and the task registry.

Every task has a config dataclass (validated in ``__post_init__``; unknown keys are errors) and a
:class:`LocomotionTask` subclass that builds its terrain and implements one ``reward_<term>`` method
per reward term. The env sums the terms and logs each one as ``info["reward/<term>"]``.

A task config is the one typed object that names a task: its class says which task it is (``cfg.task``), so the
envs take it alone, and a task name with overrides is resolved once, where it enters (the command line, a run's
``config.json``: ``task`` + ``task_overrides``):

>>> cfg = default_config("variable_terrain")
>>> cfg = make_task_config("flat", {"episode_length": 500})   # cfg.task == "flat"
>>> env = LocomotionEnv("robot.xml", cfg)

Registered tasks (the MetaMorph tasks, Gupta et al., 2022, and thesis ch. 4):
``flat``, ``incline``, ``exploration``, ``variable_terrain``,
``obstacles``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from hyperpolicy.envs.locomotion.terrain import (
    ArenaTerrain,
    InclineTerrain,
    ObstacleTerrain,
    Terrain,
    VariableTerrain,
)
from hyperpolicy.utils.config import check_field_types, config_from_dict


class SimState(Protocol):
    """What a task reads of the robot it scores (``env.RobotSim`` is one): torso ground position now and one
    control step ago, the control step in seconds and the last action applied to the motors."""

    xy: tuple[float, float]
    prev_xy: tuple[float, float]
    dt: float
    ctrl_action: np.ndarray


def _range(name: str, r: tuple, lo: float = 0.0) -> None:
    if len(r) != 2 or not r[0] <= r[1] or r[0] < lo:
        raise ValueError(
            f"config field '{name}': expected a (low, high) pair with {lo} <= low <= high, got {r!r}"
        )


def _positive(cfg: Any, *names: str) -> None:
    for n in names:
        if not getattr(cfg, n) > 0:
            raise ValueError(f"config field '{n}': must be > 0, got {getattr(cfg, n)!r}")


@dataclass(frozen=True)
class LocomotionConfig:
    """Fields shared by all locomotion tasks (defaults from the MetaMorph code, Gupta et al., 2022).

    Each registered task has its own subclass, which names the task (``task``): a config is all an env needs."""

    task: ClassVar[str] = ""
    """The registered task this config is of (a class constant, not a field: ``task_overrides`` cannot set it)."""

    frame_skip: int = 4
    """Physics steps per control step (control dt = frame_skip * timestep = 0.02 s)."""
    timestep: float = 0.005
    """MuJoCo timestep in seconds."""
    episode_length: int = 1000
    """Control steps before truncation (time limit, not a termination)."""
    reset_noise: float = 0.005
    """Uniform noise +- this on qpos and qvel at reset."""
    fall_ratio: float = 0.5
    """Terminate when the torso height above the terrain <= fall_ratio x its initial height (0: never)."""
    max_limbs: int = 12
    """Padding size L of the limb tokens."""
    max_joints: int = 2
    """Joint slots J per limb (3 for Gymnasium's humanoid)."""
    absolute_pos: bool = False
    """Context body_pos accumulated from the torso (thesis B.1) instead of relative to the parent."""
    spawn_clearance: float = 0.02
    """Gap (m) between the robot's lowest point and the terrain at spawn."""
    heightmap: bool = False
    """Add the 1410-sample height map to the observation."""
    ctrl_cost: float = 0.0
    """Weight of the ``ctrl`` reward term -ctrl_cost * sum(action^2) (0 in the reference)."""

    def __post_init__(self):
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        _positive(self, "frame_skip", "timestep", "episode_length", "max_limbs", "max_joints")
        if not 0.0 <= self.fall_ratio < 1.0:
            raise ValueError(f"config field 'fall_ratio': must be in [0, 1), got {self.fall_ratio!r}")
        if self.reset_noise < 0 or self.spawn_clearance < 0 or self.ctrl_cost < 0:
            raise ValueError("config fields 'reset_noise', 'spawn_clearance', 'ctrl_cost' must be >= 0")

    @property
    def control_dt(self) -> float:
        return self.frame_skip * self.timestep

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def make_task(self) -> LocomotionTask:
        """A new task instance of this config (per-episode state: one per simulated robot)."""
        return get_task(self.task)(self)

    @property
    def reward_terms(self) -> tuple[str, ...]:
        """The task's reward terms, in the order the env logs them (``reward/<term>``)."""
        return get_task(self.task).reward_terms


@dataclass(frozen=True)
class FlatConfig(LocomotionConfig):
    task: ClassVar[str] = "flat"
    floor_half_size: float = 100.0
    """Half size of the (infinite, rendered to this size) floor plane."""

    def __post_init__(self):
        super().__post_init__()
        _positive(self, "floor_half_size")


@dataclass(frozen=True)
class InclineConfig(LocomotionConfig):
    task: ClassVar[str] = "incline"
    fall_ratio: float = 0.2
    incline_deg: float = 10.0
    """Tilt of the floor about the y axis; uphill is +x."""

    def __post_init__(self):
        super().__post_init__()
        if not 0.0 <= self.incline_deg < 45.0:
            raise ValueError(f"config field 'incline_deg': must be in [0, 45), got {self.incline_deg!r}")


@dataclass(frozen=True)
class ExplorationConfig(LocomotionConfig):
    task: ClassVar[str] = "exploration"
    arena_size: float = 100.0
    """Side (m) of the square walled arena centred on the start."""
    cell_size: float = 1.0
    """Side (m) of the cells that earn +1 when first visited."""
    wall_height: float = 1.0
    """Height (m) of the arena walls."""

    def __post_init__(self):
        super().__post_init__()
        _positive(self, "arena_size", "cell_size", "wall_height")


@dataclass(frozen=True)
class VariableTerrainConfig(LocomotionConfig):
    task: ClassVar[str] = "variable_terrain"
    fall_ratio: float = 0.3
    heightmap: bool = True
    track_x: tuple[float, float] = (-5.0, 75.0)
    """x extent (m) of the height-field track; the robot starts at x = 0 and runs towards +x."""
    track_width: float = 16.0
    """Width (m) of the track along y."""
    resolution: float = 0.1
    """Height-field cell size (m)."""
    start_flat: float = 2.0
    """The track is flat for x < start_flat."""
    flat_half_length: tuple[float, float] = (1.0, 3.0)
    """Range of half the length (m) of a flat stretch between two features."""
    hill_height: tuple[float, float] = (0.6, 1.2)
    """Range of the height (m) of one hill."""
    hill_length: tuple[float, float] = (4.0, 8.0)
    """Length (m) of one sin^2 bump."""
    step_height: float = 0.2
    """Rise (m) of one stair step."""
    step_count: tuple[int, int] = (1, 3)
    """Steps up (then as many down) in one staircase."""
    step_tread: tuple[float, float] = (0.5, 1.0)
    """Range of the tread depth (m) of one stair step."""
    rugged_length: tuple[float, float] = (2.0, 4.0)
    """Range of the length (m) of one rugged stretch."""
    rugged_square: float = 0.4
    """Side (m) of the random-height squares of a rugged stretch."""
    rugged_height: float = 0.15
    """Largest height (m) of a rugged square."""

    def __post_init__(self):
        super().__post_init__()
        _positive(self, "track_width", "resolution", "step_height", "rugged_square", "rugged_height")
        for n in ("flat_half_length", "hill_height", "hill_length", "step_tread", "rugged_length"):
            _range(n, getattr(self, n))
        _range("step_count", self.step_count, lo=1)
        if not self.track_x[0] < -1.0 < self.start_flat < self.track_x[1]:
            raise ValueError(
                f"config field 'track_x': must contain the start flat [-1, start_flat], got "
                f"{self.track_x!r} with start_flat={self.start_flat!r}"
            )


@dataclass(frozen=True)
class ObstaclesConfig(LocomotionConfig):
    task: ClassVar[str] = "obstacles"
    heightmap: bool = True
    num_obstacles: int = 50
    """Boxes placed anew every episode."""
    obstacle_half_size: tuple[float, float] = (0.5, 1.0)
    """Range of the boxes' x and y half sizes (m)."""
    obstacle_height: float = 2.0
    """Box (and wall) height (m): too tall to climb."""
    arena_x: tuple[float, float] = (-5.0, 55.0)
    """x extent (m) of the walled arena; the robot starts at x = 0 and runs towards +x."""
    arena_width: float = 20.0
    """Width (m) of the arena along y."""
    clear_radius: float = 2.0
    """No box within this distance (per axis) of the start."""
    grid_resolution: float = 0.1
    """Cell size (m) of the rasterised height grid used for the height map."""

    def __post_init__(self):
        super().__post_init__()
        _positive(self, "num_obstacles", "obstacle_height", "arena_width", "grid_resolution")
        _range("obstacle_half_size", self.obstacle_half_size)
        if self.clear_radius < 0:
            raise ValueError(f"config field 'clear_radius': must be >= 0, got {self.clear_radius!r}")
        if len(self.arena_x) != 2 or not self.arena_x[0] < -self.clear_radius < self.clear_radius < self.arena_x[1]:
            raise ValueError(
                f"config field 'arena_x': must contain the clear zone [-{self.clear_radius}, {self.clear_radius}] "
                f"(clear_radius) around the start, got {self.arena_x!r}"
            )


# ---------------------------------------------------------------------------------------------------
# tasks
# ---------------------------------------------------------------------------------------------------
class LocomotionTask:
    """A task: terrain + reward terms. One instance per simulated robot (holds per-episode state)."""

    name = "base"
    config_cls: type[LocomotionConfig] = LocomotionConfig
    reward_terms: tuple[str, ...] = ("forward", "ctrl")

    def __init__(self, config: LocomotionConfig):
        if not isinstance(config, self.config_cls):
            raise TypeError(
                f"task '{self.name}' expects a {self.config_cls.__name__}, got {type(config).__name__}"
            )
        self.config = config

    def make_terrain(self) -> Terrain:
        return Terrain()

    def reset(self, sim: SimState) -> None:
        """Per-episode state (called after the robot is placed)."""

    # ---- reward terms (each returns a float; the env logs it as reward/<term>) -----------------
    def reward_forward(self, sim: SimState) -> float:
        """Torso x-velocity over the control step."""
        return (sim.xy[0] - sim.prev_xy[0]) / sim.dt

    def reward_ctrl(self, sim: SimState) -> float:
        if self.config.ctrl_cost == 0.0:
            return 0.0
        a = np.clip(sim.ctrl_action, -1.0, 1.0)
        return -self.config.ctrl_cost * float(np.dot(a, a))


class FlatTask(LocomotionTask):
    name = "flat"
    config_cls = FlatConfig

    def make_terrain(self) -> Terrain:
        return Terrain(self.config.floor_half_size)


class InclineTask(LocomotionTask):
    name = "incline"
    config_cls = InclineConfig

    def __init__(self, config):
        super().__init__(config)
        self.inv_cos = 1.0 / math.cos(math.radians(config.incline_deg))

    def make_terrain(self) -> Terrain:
        return InclineTerrain(self.config.incline_deg)

    def reward_forward(self, sim: SimState) -> float:
        """Speed along the slope: x-velocity / cos(theta)."""
        return (sim.xy[0] - sim.prev_xy[0]) / sim.dt * self.inv_cos


class ExplorationTask(LocomotionTask):
    name = "exploration"
    config_cls = ExplorationConfig
    reward_terms = ("exploration", "ctrl")

    def __init__(self, config):
        super().__init__(config)
        self.ncell = int(math.ceil(config.arena_size / config.cell_size))
        self.visited = np.zeros((self.ncell, self.ncell), bool)

    def make_terrain(self) -> Terrain:
        return ArenaTerrain(self.config.arena_size, self.config.wall_height)

    def _cell(self, xy) -> tuple[int, int]:
        c = self.config
        i = int((xy[0] + c.arena_size / 2) // c.cell_size)
        j = int((xy[1] + c.arena_size / 2) // c.cell_size)
        return min(max(i, 0), self.ncell - 1), min(max(j, 0), self.ncell - 1)

    def reset(self, sim: SimState) -> None:
        self.visited[:] = False
        self.visited[self._cell(sim.xy)] = True

    @property
    def num_visited(self) -> int:
        return int(self.visited.sum())

    def reward_exploration(self, sim: SimState) -> float:
        """+1 the first time the torso enters a cell."""
        cell = self._cell(sim.xy)
        if self.visited[cell]:
            return 0.0
        self.visited[cell] = True
        return 1.0


class VariableTerrainTask(LocomotionTask):
    name = "variable_terrain"
    config_cls = VariableTerrainConfig

    def make_terrain(self) -> Terrain:
        return VariableTerrain(self.config)


class ObstaclesTask(LocomotionTask):
    name = "obstacles"
    config_cls = ObstaclesConfig

    def make_terrain(self) -> Terrain:
        return ObstacleTerrain(self.config)


# ---------------------------------------------------------------------------------------------------
# registry
# ---------------------------------------------------------------------------------------------------
TASKS: dict[str, type[LocomotionTask]] = {}


def register_task(cls: type[LocomotionTask]) -> type[LocomotionTask]:
    if cls.name in TASKS:
        raise ValueError(f"locomotion task '{cls.name}' is already registered")
    if cls.config_cls.task != cls.name:
        raise ValueError(f"locomotion task '{cls.name}': its config {cls.config_cls.__name__} names task "
                         f"'{cls.config_cls.task}' (set {cls.config_cls.__name__}.task = '{cls.name}')")
    TASKS[cls.name] = cls
    return cls


for _cls in (FlatTask, InclineTask, ExplorationTask, VariableTerrainTask, ObstaclesTask):
    register_task(_cls)


def list_tasks() -> list[str]:
    return list(TASKS)


def get_task(name: str) -> type[LocomotionTask]:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown locomotion task '{name}'; registered: {', '.join(TASKS)}") from None


def default_config(task: str) -> LocomotionConfig:
    """The task's config with the reference defaults."""
    return get_task(task).config_cls()


def make_task_config(task: str | LocomotionConfig, overrides: Mapping[str, Any] | LocomotionConfig | None = None,
                     **more: Any) -> LocomotionConfig:
    """The typed config of a task, built once where a task enters as a name: ``task`` (a registered name, or a
    config to start from) with ``overrides`` (a dict of fields, e.g. a run's ``task_overrides``, or a config of
    that task) and then ``more`` applied.

    Unknown keys raise ValueError naming them and the valid fields; a config of another task than ``task``
    raises ValueError.
    """
    if isinstance(task, LocomotionConfig):
        if isinstance(overrides, LocomotionConfig):
            raise ValueError(f"make_task_config: two configs given ({type(task).__name__} and "
                             f"{type(overrides).__name__}); give the task's config once")
        base, name = dataclasses.asdict(task), task.task
    else:
        base, name = {}, task
    cls = get_task(name).config_cls
    if type(task) is cls and not overrides and not more:
        return task  # already the typed config: nothing to resolve
    if isinstance(overrides, LocomotionConfig):
        if not isinstance(overrides, cls):
            raise ValueError(f"task '{name}' expects a {cls.__name__}, got {type(overrides).__name__}")
        fields = {**dataclasses.asdict(overrides), **more}
    else:
        fields = {**base, **(overrides or {}), **more}
    return config_from_dict(cls, fields, what=f"task '{name}' ({cls.__name__})")
