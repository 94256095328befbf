"""``hyperpolicy train`` and ``hyperpolicy eval``: PPO runs of the morphology-control policies."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hyperpolicy.cli import CLIError
from hyperpolicy.cli.options import positive_int
from hyperpolicy.morphology.design.robotset import robot_files
from hyperpolicy.runs.layout import RunDir
from hyperpolicy.utils.config import CONFIG_SUFFIXES, json_object, json_plain, json_show, read_config_file

DEFAULTS = {"task": "flat", "preset": "cpu", "seed": 0}
"""Values of the run-defining options when a new run does not give them (with --resume: the run's)."""

if TYPE_CHECKING:  # pragma: no cover
    from hyperpolicy.rl.config import TrainConfig


@dataclass(frozen=True)
class ProgressOption:
    """How a trainer shows its progress: not part of the run's config (``--resume`` takes it from the command
    line). Its flag is generated like the config flags (``--progress on|off``, as ``vla train``'s)."""

    progress: bool = True
    """Show a tqdm progress bar with the ETA on stderr while it is a terminal (never in a log file); the log
    lines are the same either way."""


def add_progress_flag(parser) -> None:
    """``--progress on|off`` (:class:`ProgressOption`); :func:`progress_of` reads it back."""
    from hyperpolicy.utils.config import add_config_flags

    parser.set_defaults(progress_flag=add_config_flags(parser, ProgressOption))


def progress_of(args) -> bool:
    """The ``--progress`` of a command line (default on)."""
    return args.progress_flag.values(args).get("progress", ProgressOption.progress)


def json_arg(text: str | None, what: str) -> dict:
    """The JSON object given to option ``what`` ({} when not given), as a command-line error."""
    try:
        return json_object(text, what)
    except ValueError as e:
        raise CLIError(str(e)) from e


def typed_json(text: str | None, what: str, cls: type | None) -> dict:
    """:func:`json_arg` of option ``what``, its values checked against the fields of config dataclass ``cls`` (a
    string where a number belongs is a command-line error naming the option and the field; keys that are not
    fields are left to the config, which names them)."""
    from hyperpolicy.utils.config import check_dict_types

    data = json_arg(text, what)
    if cls is not None:
        try:
            check_dict_types(cls, data, what)
        except ValueError as e:
            raise CLIError(str(e)) from e
    return data


CONFIG_HELP = ("config file (" + "|".join(s.lstrip(".") for s in CONFIG_SUFFIXES) + ") of this trainer's config "
               "fields, e.g. a run's own RUN/config.json to reproduce it (its bookkeeping keys, such as 'kind' and the "
               "derived 'policy_config', are checked or ignored); flags and JSON options override it; an unknown key "
               "is refused")
"""The ``--config`` help shared by the trainers."""


def config_file_fields(path: str, cls: type, kind: str, derived: tuple[str, ...] = (),
                       what: str = "--config") -> dict:
    """The fields of dataclass ``cls`` in config file ``path``: a file of its fields, or a run's own
    ``config.json`` (its ``kind``, when present, must be ``kind``; the ``derived`` keys that the run records for
    reference are dropped). A missing or malformed file, another trainer's run or a key that is not a field is a
    command-line error naming the file (and the key)."""
    try:
        data = read_config_file(path, what)
    except ValueError as e:
        raise CLIError(str(e)) from e
    where = f"{what} {path}"
    if "kind" in data and data["kind"] != kind:
        raise CLIError(f"{where}: the config of a '{data['kind']}' run (field 'kind'); this command trains "
                       f"'{kind}' runs")
    data = {k: v for k, v in data.items() if k != "kind" and k not in derived}
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - valid)
    if unknown:
        raise CLIError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(valid)}")
    return data


def register(sub) -> None:
    from hyperpolicy.envs.locomotion.tasks import TASKS, list_tasks
    from hyperpolicy.policies import POLICIES, PRESETS
    from hyperpolicy.policies.common import ENV_DIM_FIELDS
    from hyperpolicy.rl.config import PPO_PRESETS, PPOConfig, TrainConfig
    from hyperpolicy.utils.config import add_config_flags

    p = sub.add_parser("train", help="train a morphology-control policy with PPO",
                       description="Every field of the run's configs has a flag (help: the field's docstring). "
                                   "Precedence: preset < --config FILE < JSON option (--ppo-config ...) < flag.")
    p.add_argument("--config", default=None, metavar="FILE", help=CONFIG_HELP)
    train_flags = add_config_flags(p, TrainConfig, extra={
        "policy": {"choices": sorted(POLICIES), "required": False, "default": None,
                   "help": "Registered policy to train (required unless --resume)."},
        "task": {"choices": list_tasks(), "required": False, "default": None,
                 "help": f"Registered locomotion task (default {DEFAULTS['task']})."},
        "robots": {"nargs": None, "type": str, "metavar": "PATH", "required": False, "default": None,
                   "help": "Robot set dir (xml/ + metadata/), folder of XMLs or a file: the training pool "
                           "(required unless --resume)."},
        "preset": {"choices": PRESETS, "help": f"Model size preset (default {DEFAULTS['preset']}).", "default": None},
        "seed": {"default": None, "help": f"Seed of the run (default {DEFAULTS['seed']})."},
    })
    p.add_argument("--ppo-preset", choices=sorted(PPO_PRESETS), default=None,
                   help="PPO schedule: 'thesis' = the reference run for the task (32 x 2560 steps per iteration, "
                        "100M/200M steps; for GPU machines), 'cpu' = sized for 2 cores (default: --preset)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last intact checkpoint; its config comes from the run "
                        "(a flag that differs from it is refused, except --total-steps, which extends the run)")
    p.add_argument("--checkpoint", default=None, metavar="NAME",
                   help="with --resume: continue from RUN/checkpoints/NAME instead of the last one (newer "
                        "checkpoints are set aside)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch threads of the PPO update (default: $OMP_NUM_THREADS if set, else 1; the rollout "
                        "always acts on one thread). More than 1 pays only on an otherwise idle machine: with "
                        "another job on the cores it collapses (docs/design.md, 'Threads and workers')")
    p.add_argument("--policy-config", default=None, help="JSON object of policy config fields")
    p.add_argument("--task-config", default=None, help="JSON object of task config fields")
    p.add_argument("--ppo-config", default=None, help="JSON object of PPO config fields")
    add_progress_flag(p)
    flags = {
        "train": train_flags,
        "ppo": add_config_flags(p, PPOConfig, title="PPO (PPOConfig)", default_note="the PPO preset's"),
        "policy": add_config_flags(p, {k: cls.config_class for k, cls in POLICIES.items()}, option="policy",
                                   title="policy (the --policy's config; environment dimensions are filled in)",
                                   exclude=ENV_DIM_FIELDS, default_note="the --preset's or the policy's"),
        "task": add_config_flags(p, {k: t.config_cls for k, t in TASKS.items()}, option="task",
                                 title="task (the --task's config)", default_note="the task's"),
    }
    p.set_defaults(func=train_cmd, config_flags=flags)

    e = sub.add_parser("eval", help="evaluate a trained run per robot")
    e.add_argument("--run", required=True)
    e.add_argument("--robots", required=True)
    e.add_argument("--episodes", type=positive_int, default=2, help="episodes per robot (>= 1)")
    e.add_argument("--deterministic", action="store_true", help="use the action mean")
    e.add_argument("--task", default=None, help="evaluate on another task than the run's")
    e.add_argument("--json", default=None, help="write the results here")
    e.add_argument("--checkpoint", default=None, metavar="NAME",
                   help="evaluate RUN/checkpoints/NAME (default: the newest intact checkpoint)")
    e.set_defaults(func=eval_cmd)

    k = sub.add_parser("pack-run", help="weights-only copy of a trained run (PPO, distilled student or DAgger "
                                        "folder) to ship (no optimizer state)")
    k.add_argument("--run", required=True)
    k.add_argument("--out", required=True, help="output directory (must not exist)")
    k.add_argument("--command", dest="train_command", default=None,  # (dest: args.command names the subcommand)
                   help="the command that trained the run, recorded in the summary")
    k.add_argument("--heldout", default=None,
                   help="held-out robots of unseen topology to ship with it (robot set or folder of XMLs), as heldout/")
    k.add_argument("--half", action="store_true", help="store the weights in fp16 (distilled students)")
    k.set_defaults(func=pack_cmd)


def train_config(args) -> TrainConfig:
    """The TrainConfig of a ``train`` command line: PPO preset < family traits < --config FILE < JSON options <
    flags."""
    from hyperpolicy.envs.locomotion.tasks import TASKS
    from hyperpolicy.policies import POLICIES, ppo_overrides
    from hyperpolicy.rl.config import PPO_PRESETS, PPOConfig, TrainConfig
    from hyperpolicy.utils.config import ConfigFlagError, config_from_dict

    config = getattr(args, "config", None)
    file = config_file_fields(config, TrainConfig, "ppo", derived=("policy_config",)) if config else {}
    where = f"--config {config}"
    for name in ("policy", "task", "seed", "preset"):  # the file's values where the flag is not given
        if getattr(args, name) is None and name in file:
            setattr(args, name, file[name])
    robots = robot_files(args.robots, "--robots") if args.robots is not None else file_robots(file, config)
    missing = [flag for flag in ("--policy", "--robots") if (robots if flag == "--robots" else args.policy) is None]
    if missing:
        raise CLIError(f"{' and '.join(missing)} {'is' if len(missing) == 1 else 'are'} required (unless --resume)"
                       + (f"; {config} does not give {'it' if len(missing) == 1 else 'them'}" if config else ""))
    flags = args.config_flags
    for name, value in DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    check_file_choices(args, file, where)
    try:
        policy = {**_file_dict(file, "policy_overrides", where),
                  **typed_json(args.policy_config, "--policy-config", POLICIES[args.policy].config_class),
                  **flags["policy"].values(args, args.policy)}
        task = {**_file_dict(file, "task_overrides", where),
                **typed_json(args.task_config, "--task-config", TASKS[args.task].config_cls),
                **flags["task"].values(args, args.task)}
        if args.ppo_preset is not None and "ppo" in file:
            raise CLIError(f"--ppo-preset {args.ppo_preset} conflicts with the PPO config in {config} (field "
                           f"'ppo'): give one of them")
        ppo_preset = args.ppo_preset or args.preset
        ppo = {**PPO_PRESETS[ppo_preset](args.task).__dict__, **ppo_overrides(args.policy, ppo_preset),
               **_file_dict(file, "ppo", where)}
        if "ppo" in file:  # the file's PPO fields alone first: an error in them names the file
            check_file_config(PPOConfig, ppo, f"{where}: ppo")
        ppo.update({**typed_json(args.ppo_config, "--ppo-config", PPOConfig), **flags["ppo"].values(args)})
        init_weights = flags["train"].values(args).get("init_weights", file.get("init_weights"))
    except ConfigFlagError as e:
        raise CLIError(str(e)) from e
    return TrainConfig(policy=args.policy, task=args.task, robots=tuple(robots), seed=args.seed, preset=args.preset,
                       policy_overrides=policy, task_overrides=task, ppo=config_from_dict(PPOConfig, ppo),
                       init_weights=init_weights)


def check_file_config(cls: type, data: dict, where: str):
    """Dataclass ``cls`` built from ``data`` (the fields a --config file gave, on their defaults), its types
    checked first: a wrong type, a NaN or a value out of range is a command-line error naming ``where`` (the file)
    and the field."""
    from hyperpolicy.utils.config import check_dict_types, config_from_dict

    try:
        check_dict_types(cls, data, where)
        return config_from_dict(cls, data, where)
    except (TypeError, ValueError) as e:
        raise CLIError(str(e) if str(e).startswith(where) else f"{where}: {e}") from e


def _file_dict(file: dict, key: str, where: str) -> dict:
    """Field ``key`` of a --config file's fields: an object ({} when absent)."""
    value = file.get(key, {})
    if not isinstance(value, dict):
        raise CLIError(f"{where}: field '{key}' must be an object, got {json.dumps(value)}")
    return value


def file_robots(file: dict, config: str | None) -> list[str] | None:
    """The training robots of a --config file (None: it names none): a robot set or folder, or a list of MJCF
    files; relative paths are read against the file's folder when they lie there (a run's own ``robots/...``),
    else against the working directory."""
    if "robots" not in file:
        return None
    where, value = f"--config {config}", file["robots"]
    base = Path(config).parent

    def resolve(p: str) -> str:
        return str(base / p) if not Path(p).is_absolute() and (base / p).exists() else p

    if isinstance(value, str):
        return robot_files(resolve(value), f"{where}: robots")
    if not isinstance(value, list) or not value or not all(isinstance(r, str) for r in value):
        raise CLIError(f"{where}: field 'robots' must be a robot set or folder, or a non-empty list of MJCF files")
    out = [resolve(r) for r in value]
    lost = [r for r in out if not Path(r).is_file()]
    if lost:
        raise CLIError(f"{where}: robot file(s) not found: {', '.join(lost)}")
    return out


def check_file_choices(args, file: dict, where: str) -> None:
    """Refuse a --config file's policy, task, preset or seed that its flag would not take, naming the file."""
    from hyperpolicy.envs.locomotion.tasks import list_tasks
    from hyperpolicy.policies import POLICIES, PRESETS

    for name, choices in (("policy", sorted(POLICIES)), ("task", list_tasks()), ("preset", list(PRESETS))):
        if name in file and getattr(args, name) == file[name] and file[name] not in choices:
            raise CLIError(f"{where}: field '{name}': {json.dumps(file[name])} is not one of {choices}")
    if "seed" in file and args.seed == file["seed"] and (not isinstance(file["seed"], int)
                                                         or isinstance(file["seed"], bool)):
        raise CLIError(f"{where}: field 'seed' must be an int, got {json.dumps(file['seed'])}")


def update_threads(args) -> int:
    """Torch threads of the update: --threads, else $OMP_NUM_THREADS, else 1 (docs/design.md, "Threads and
    workers")."""
    import os

    if args.threads is not None:
        return args.threads
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.isdigit() and int(env) > 0 else 1


def train_cmd(args) -> int:
    from hyperpolicy.cli.options import check_run_out
    from hyperpolicy.rl.evaluate import load_train_config
    from hyperpolicy.rl.ppo import train
    from hyperpolicy.runs import load_checkpoint
    from hyperpolicy.runs.lock import check_folder, check_free
    from hyperpolicy.utils.dist import init_distributed, is_main, shutdown_distributed
    from hyperpolicy.utils.io import torch_threads

    out = Path(args.out)
    started = init_distributed()  # under torchrun (rank 0 alone changes the run; the others wait for it)
    try:
        if args.resume:
            if args.config is not None:
                raise CLIError(f"--config {args.config} defines a new run; with --resume the run's own config "
                               f"is used")
            rd = RunDir(out)
            if not rd.exists():
                raise CLIError(f"--resume: {out} holds no run (no {rd.config_path.name})")
            if is_main():  # before reading it: another writer is the likelier story. Rank 0 alone: two ranks
                check_free(rd.path, "PPO run")  # probing the lock at once made one of them see the other as a writer
            if rd.never_checkpointed():  # a failed start: nothing to continue (and nothing of it changes)
                raise CLIError(f"--resume: {rd.no_checkpoint_message()}")
            cfg, _ = load_train_config(rd)
            total_steps = check_resume_flags(args, cfg, rd)
            # the checkpoint to continue from must load before anything of the run changes; the trainer writes a
            # new budget only once the checkpoint, the architecture and the env state have loaded
            load_checkpoint(rd.path, args.checkpoint, log=lambda s: None)
            if total_steps is not None and total_steps != cfg.ppo.total_steps:
                check_budget(rd, cfg, total_steps)
        else:
            if args.checkpoint is not None:
                raise CLIError("--checkpoint picks the checkpoint to continue from: it needs --resume")
            check_folder(out, "PPO run")  # an --out that is a file: before the robots are read
            check_run_out(out)  # nor a dataset (a demonstration or distillation dataset)
            cfg = train_config(args)
        with torch_threads(update_threads(args)):
            train(cfg, out, resume=args.resume, checkpoint=args.checkpoint, progress=progress_of(args),
                  total_steps=total_steps if args.resume else None)
    finally:
        shutdown_distributed(started)
    if is_main():
        print(f"run written to {out}")
    return 0


def check_resume_flags(args, cfg: TrainConfig, rd: RunDir) -> int | None:
    """Refuse every run-defining option given with ``--resume`` whose value differs from the run's config
    (the run's architecture and schedule come from ``RUN/config.json``, never from flags); an equal value
    is fine. ``--total-steps`` is the one budget field that may change: its value is returned (None: not
    given)."""
    from hyperpolicy.utils.config import ConfigFlagError

    if args.ppo_preset is not None:
        raise CLIError(f"--ppo-preset cannot be combined with --resume: the PPO config of {rd.path} is saved in "
                       f"{rd.config_path}")
    flags = args.config_flags
    saved_policy = rd.read_config().get("policy_config", {})
    task_cfg = cfg.task_config
    sources = (  # (JSON option, flags, the run's values)
        ("--ppo-config", flags["ppo"], lambda: flags["ppo"].values(args), dataclasses.asdict(cfg.ppo)),
        ("--policy-config", flags["policy"], lambda: flags["policy"].values(args, cfg.policy), saved_policy),
        ("--task-config", flags["task"], lambda: flags["task"].values(args, cfg.task), dataclasses.asdict(task_cfg)),
    )
    given = [(f"--{k} {json_show(getattr(args, k))}", k, getattr(args, k), getattr(cfg, k))
             for k in ("policy", "task", "seed", "preset")
             if getattr(args, k) is not None]  # (option as given, field, given value, the run's value)
    try:
        for json_option, fl, flag_values, saved in sources:
            given += [(f"{json_option} '{json.dumps({k: v})}'", k, v, saved.get(k, _MISSING))
                      for k, v in json_arg(getattr(args, json_option[2:].replace("-", "_")), json_option).items()]
            given += [(f"{fl.fields[k]} {json_show(v)}", k, v, saved.get(k, _MISSING))
                      for k, v in flag_values().items()]
    except ConfigFlagError as e:
        raise CLIError(str(e)) from e
    total_steps = None
    for option, name, value, saved in given:
        if name == "total_steps" and option.startswith(("--total-steps", "--ppo-config")):
            total_steps = value
            continue
        if saved is _MISSING:
            raise CLIError(f"{option}: '{name}' is not a field of the run's config ({rd.config_path})")
        if json_plain(value) != json_plain(saved):
            raise CLIError(f"{option} conflicts with the run's config ({name} = {json_show(saved)} in "
                           f"{rd.config_path}); with --resume the run's config is used (only --total-steps may "
                           f"change, to extend the run)")
    if args.robots is not None:
        given_robots = robot_files(args.robots, "--robots")
        if sorted(Path(f).read_bytes() for f in given_robots) != sorted(Path(f).read_bytes() for f in cfg.robots):
            raise CLIError(f"--robots {args.robots} conflicts with the run's training robots ({len(cfg.robots)} "
                           f"in {rd.config_path}); with --resume the run's robots are used")
    return total_steps


_MISSING = object()


def check_budget(rd: RunDir, cfg: TrainConfig, total_steps: int) -> None:
    """Refuse a new ``total_steps`` (the run's only budget field) that is no valid budget, or below what the run
    has already trained (the trainer writes it into ``RUN/config.json`` once the run has loaded)."""
    try:
        extended = dataclasses.replace(cfg.ppo, total_steps=total_steps)
    except (TypeError, ValueError) as e:
        raise CLIError(f"--total-steps {total_steps}: {e}") from e
    state = rd.last_state() or {}
    done_steps = int(state.get("global_step", 0))
    world = int(state.get("world_size", 1))  # a run trained under torchrun: its ranks share the budget
    new_iters = extended.iterations(world)
    if new_iters < int(state.get("iteration", 0)):
        raise CLIError(f"--total-steps {total_steps}: the run has already trained {done_steps} steps "
                       f"({state['iteration']} iterations of {cfg.ppo.batch_size * world}); give at least that many")


def eval_cmd(args) -> int:
    from hyperpolicy.cli.options import check_output_file
    from hyperpolicy.rl.evaluate import evaluate_policy, load_run, run_task_config
    from hyperpolicy.utils.io import atomic_write_json

    check_output_file(args.json, "--json")  # before the evaluation, not after it
    run = load_run(args.run, args.checkpoint)
    robots = robot_files(args.robots)
    task = run_task_config(run, args.task)  # the run's task config, or --task with the run's overrides: once
    res = evaluate_policy(run, robots, episodes=args.episodes, deterministic=args.deterministic, task=task)
    width = max(len(n) for n in res["per_robot"])
    for name, r in res["per_robot"].items():
        print(f"{name:<{width}}  return {r['return']:9.1f} ± {r['return_std']:7.1f}   length {r['length']:6.0f}")
    print(f"{'mean':<{width}}  return {res['mean_return']:9.1f}             length {res['mean_length']:6.0f}")
    cost = inference_cost(run, robots[0], task)
    print(f"cost on {Path(robots[0]).stem}: actor {cost['actor_params']:,} params, {cost['step_flops']:,} FLOPs per "
          f"control step, {cost['generation_flops']:,} FLOPs per generation call (once per robot)")
    if args.json:
        atomic_write_json(args.json, {"run": str(args.run), "robots": str(args.robots), **res, "cost": cost})
    return 0


def pack_cmd(args) -> int:
    from hyperpolicy.rl.evaluate import pack_run

    if Path(args.out).exists():
        raise CLIError(f"--out {args.out} already exists")
    run = Path(args.run)
    if (run / "dagger.json").exists():  # a DAgger folder: its final student
        run = run / "student"
    if RunDir(run).kind() == "distill":  # a distilled (universal) student, with the robots of its data
        from hyperpolicy.distill.dataset import read_manifest
        from hyperpolicy.distill.train import load_student, pack_student

        data = Path(load_student(run).config.data)
        robots = [str(data / r["xml"]) for r in read_manifest(data)["robots"]]
        out = pack_student(run, args.out, robots, heldout=args.heldout, command=args.train_command, half=args.half)
    else:
        if args.half:
            raise CLIError("--half is for distilled students; a PPO run is packed as it trained")
        out = pack_run(args.run, args.out, args.train_command, heldout=args.heldout)
        from hyperpolicy.runs.card import write_card

        write_card(out)  # README.md (a distilled student gets it inside pack_student's atomic write)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"packed {args.run} into {out} ({size / 1e6:.2f} MB)")
    return 0


def inference_cost(run, robot: str, task=None) -> dict[str, int]:
    """Actor parameters and FLOPs (per control step, per generation call) on one robot, batch 1; ``task``: a
    typed task config or a task name (default: the run's task config)."""
    from hyperpolicy.envs.locomotion import LocomotionEnv
    from hyperpolicy.policies import policy_cost
    from hyperpolicy.rl.evaluate import run_task_config

    env = LocomotionEnv(robot, run_task_config(run, task), context_bounds=run.bounds)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    return policy_cost(run.policy, run.batch({k: v[None] for k, v in obs.items()}))
