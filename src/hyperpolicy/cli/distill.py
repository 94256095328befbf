"""HyperDistill commands: the steps of the pipeline.

    hyperpolicy pd       --robots TRAIN --variants-per-robot 9 --out PD         PD robots (mutants)
    hyperpolicy collect  --teacher RUN --robots PD --transitions-per-robot N --out DATA
    hyperpolicy distill  --data DATA --student hyperdistill --out RUN [--eval-robots ...]
    hyperpolicy export   --run RUN --robot ROBOT.xml --out FILE.npz|.onnx|.safetensors
    hyperpolicy imitation --run RUN --data HELDOUT_DATA          KL to the teacher on unseen robots' states
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from hyperpolicy.cli import CLIError
from hyperpolicy.cli.train import (
    CONFIG_HELP,
    add_progress_flag,
    check_file_config,
    config_file_fields,
    json_arg,
    progress_of,
    typed_json,
)
from hyperpolicy.morphology.design.robotset import robot_files
from hyperpolicy.runs.layout import RunDir

if TYPE_CHECKING:  # pragma: no cover
    from hyperpolicy.distill.config import DistillConfig


def register(sub) -> None:
    from hyperpolicy.distill.adapt import AdaptConfig
    from hyperpolicy.distill.config import DISTILL_PRESETS, DistillConfig
    from hyperpolicy.distill.dagger import DaggerConfig
    from hyperpolicy.distill.export import FORMATS
    from hyperpolicy.distill.students import STUDENTS
    from hyperpolicy.utils.config import add_config_flags, field_docs
    from hyperpolicy.utils.precision import PRECISIONS

    p = sub.add_parser("pd", help="policy-distillation robots: the training robots + 1-3-mutation variants")
    p.add_argument("--robots", required=True, help="training robots: robot set dir (xml/ + metadata/), folder of "
                                                   "XMLs or a file")
    p.add_argument("--variants-per-robot", type=int, default=9)
    p.add_argument("--no-originals", action="store_true", help="leave the training robots out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output robot-set directory (must not exist)")
    p.set_defaults(func=pd_cmd)

    p = sub.add_parser("collect", help="roll out a teacher on robots and store distillation data")
    p.add_argument("--teacher", required=True, help="trained PPO run directory")
    p.add_argument("--robots", required=True, help="robot set, folder of XMLs or one XML")
    p.add_argument("--transitions-per-robot", type=int, default=8000, help="(thesis: 8000)")
    p.add_argument("--envs-per-robot", type=int, default=4)
    p.add_argument("--robots-per-batch", type=int, default=16, help="robots simulated together")
    p.add_argument("--deterministic", action="store_true", help="execute the teacher's mean, not samples")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="dataset directory")
    p.add_argument("--resume", action="store_true", help="continue an interrupted collection in --out")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=collect_cmd)

    p = sub.add_parser("distill", help="train a student on distillation data (torchrun for DDP)",
                       description="Every DistillConfig field has a flag (help: the field's docstring). "
                                   "Precedence: --preset < --config < --student-config < flag.")
    docs = field_docs(DistillConfig)
    robots = {"nargs": None, "type": str, "metavar": "PATH"}
    distill_flags = add_config_flags(p, DistillConfig, exclude=("student_overrides", "init_from", "chunks"), extra={
        "data": {"metavar": "DIR", "required": False,
                 "help": docs["data"] + " Required, unless --experts (DAgger from experts) is given."},
        "student": {"choices": sorted(STUDENTS)},
        "precision": {"choices": list(PRECISIONS)},
        "epochs": {"help": docs["epochs"] + " (default: the --preset's)"},
        "batch_size": {"help": docs["batch_size"] + " (default: the --preset's)"},
        "eval_robots": {**robots, "help": docs["eval_robots"] + " A robot set, folder of XMLs or a file."},
        "heldout_robots": {**robots, "help": docs["heldout_robots"] + " A robot set, folder of XMLs or a file."},
    })
    p.add_argument("--preset", choices=sorted(DISTILL_PRESETS), default="cpu",
                   help="epochs and batch: thesis = 150 x 5120, cpu = 20 x 1024 (default %(default)s)")
    p.add_argument("--student-config", default=None, help="JSON object of student policy config overrides")
    p.add_argument("--config", default=None, metavar="FILE|JSON",
                   help="DistillConfig fields: a JSON object (text starting with '{'), or a " + CONFIG_HELP)
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true")
    add_progress_flag(p)
    dagger_flags = add_config_flags(p, DaggerConfig, title="DAgger from experts (with --experts; GET-Zero's route)",
                                    exclude=[f for f in DAGGER_SHARED] + ["student_overrides"], extra={
        "experts": {"required": False, "metavar": "DIR",
                    "help": "Experts folder(s) (`hyperpolicy experts train`): distil them with DAgger instead of "
                            "training on a fixed --data set; rerun the same command to continue"},
        "robots": {**robots, "help": "Training robots (a robot set, folder of XMLs or a file); default: every "
                                     "expert's robot."},
    })
    p.set_defaults(func=distill_cmd, config_flags=distill_flags, dagger_flags=dagger_flags)

    p = sub.add_parser("adapt", help="a new robot: generate its specialist, fine-tune it with PPO, export it",
                       description="The universal HyperDistill student (a distillation run, or a DAgger folder of "
                                   "`distill --experts`) generates the robot's specialist zero-shot; PPO fine-tunes "
                                   "it from the generated weights; both are written as specialist .npz files. "
                                   "Rerun the same command to continue an interrupted fine-tuning.")
    p.add_argument("--run", required=True, help="universal student: distillation run or DAgger folder")
    p.add_argument("--robot", required=True, help="the new robot's MJCF")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="config file (json|yaml|yml) of AdaptConfig fields; flags override it; an unknown key is "
                        "refused")
    p.set_defaults(func=adapt_cmd, adapt_flags=add_config_flags(p, AdaptConfig, title="fine-tuning (AdaptConfig)"))

    p = sub.add_parser("imitation", help="KL(teacher || student) of a distilled student on a dataset's states")
    p.add_argument("--run", required=True, help="distillation run")
    p.add_argument("--data", required=True, help="teacher rollouts, e.g. `collect` on held-out robots")
    p.add_argument("--json", default=None)
    p.set_defaults(func=imitation_cmd)

    p = sub.add_parser("export", help="generate a robot's specialist MLP once and write it")
    p.add_argument("--run", required=True, help="distillation run (hyperdistill student)")
    p.add_argument("--robot", required=True, help="robot MJCF (seen in training or not)")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="file format (default: from the --out suffix: .npz, .onnx or .safetensors)")
    p.add_argument("--out", required=True, help="output file; its suffix names the format (must not exist)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists (atomically, once the "
                                                        "specialist is written)")
    p.set_defaults(func=export_cmd)


def pd_cmd(args) -> int:
    from hyperpolicy.distill.pd import PDConfig, make_pd_robots
    from hyperpolicy.morphology.design import load_robots, write_robot_set

    if Path(args.out).exists():
        raise CLIError(f"--out {args.out} already exists")
    cfg = PDConfig(variants_per_robot=args.variants_per_robot, include_originals=not args.no_originals,
                   seed=args.seed)
    train = load_robots(args.robots)
    robots, log = make_pd_robots(train, cfg)
    write_robot_set(args.out, robots, seed=args.seed,
                    provenance={"command": "pd", "source": str(args.robots), "config": cfg.__dict__, "mutants": log})
    print(f"wrote {len(robots)} PD robots ({len(log)} mutants of {len(train)} robots) to {args.out}")
    return 0


def collect_cmd(args) -> int:
    from hyperpolicy.cli.options import check_run_out, dataset_of
    from hyperpolicy.distill.collect import collect
    from hyperpolicy.rl.evaluate import load_run
    from hyperpolicy.runs.lock import check_folder

    check_folder(args.out, "distillation dataset")  # an --out that is a file: before any work
    found = dataset_of(args.out)  # a distillation dataset of its own is collect's (--resume continues it)
    if found is not None and (found[0] != Path(args.out).resolve() or "distillation" not in found[1]):
        check_run_out(args.out)  # its message: a demonstration dataset, or a folder inside another dataset
    robots = robot_files(args.robots)
    teacher = load_run(args.teacher)
    collect(teacher, robots, args.transitions_per_robot, args.out,
            envs_per_robot=args.envs_per_robot, robots_per_batch=args.robots_per_batch, seed=args.seed,
            deterministic=args.deterministic, resume=args.resume, progress=not args.no_progress)
    return 0


DAGGER_SHARED = ("student", "seed", "batch_size", "lr", "eval_episodes", "heldout_robots")
"""DistillConfig fields that a DAgger run (``distill --experts``) takes from the distill flags."""


def dagger_config(args):
    """The DaggerConfig of ``distill --experts``: its own flags plus the shared distill flags."""
    from hyperpolicy.distill.dagger import DaggerConfig
    from hyperpolicy.utils.config import ConfigFlagError

    try:
        given = args.config_flags.values(args)
        d = {**args.dagger_flags.values(args)}
    except ConfigFlagError as e:
        raise CLIError(str(e)) from e
    other = sorted(args.config_flags.fields[k] for k in given if k not in DAGGER_SHARED)
    if other or args.config is not None or args.resume:
        bad = other + (["--config"] if args.config is not None else []) + (["--resume"] if args.resume else [])
        raise CLIError(f"{', '.join(bad)}: not used with --experts (DAgger takes --student, --seed, --batch-size, "
                       f"--lr, --eval-episodes, --heldout-robots and its own flags; rerun the same command to "
                       f"continue a run)")
    d.update({k: v for k, v in given.items() if k in DAGGER_SHARED})
    d["student_overrides"] = json_arg(args.student_config, "--student-config")
    for k, option in (("robots", "--robots"), ("heldout_robots", "--heldout-robots")):
        if isinstance(d.get(k), str):
            d[k] = tuple(robot_files(d[k], option))
    try:
        return DaggerConfig(**d)
    except (TypeError, ValueError) as e:
        raise CLIError(str(e)) from e


def distill_config(args) -> DistillConfig:
    """The DistillConfig of a ``distill`` command line: --preset < --config JSON < flags."""
    from hyperpolicy.distill.config import DISTILL_PRESETS, DistillConfig

    dagger_only = sorted(args.dagger_flags.fields[k] for k in args.dagger_flags.values(args))
    if dagger_only:
        raise CLIError(f"{', '.join(dagger_only)}: DAgger flags, used only with --experts")
    given = config_arg(args.config)
    overrides = {**given.get("student_overrides", {}), **json_arg(args.student_config, "--student-config")}
    d = {**DISTILL_PRESETS[args.preset], **given, "student_overrides": overrides, **args.config_flags.values(args)}
    if d.get("data") is None:
        raise CLIError("--data is required (or --experts, for DAgger from experts)")
    for k in ("eval_robots", "heldout_robots"):
        if isinstance(d.get(k), str):
            d[k] = tuple(robot_files(d[k], f"--{k.replace('_', '-')}"))
    return DistillConfig.from_dict(d)


def config_arg(text: str | None) -> dict:
    """The DistillConfig fields of ``distill --config``: a JSON object (text starting with ``{``), or a config
    file (JSON or YAML), e.g. a distillation run's own ``config.json`` (its ``kind`` must be ``distill``; the
    recorded ``policy`` and ``policy_config`` are derived from the student and dropped). A file's fields are
    checked on their own first, so that an error in them names the file."""
    from hyperpolicy.distill.config import DistillConfig

    if not text:
        return {}
    if text.lstrip().startswith("{"):
        return typed_json(text, "--config", DistillConfig)
    fields = config_file_fields(text, DistillConfig, "distill", derived=("policy", "policy_config"))
    if not isinstance(fields.get("student_overrides", {}), dict):
        raise CLIError(f"--config {text}: field 'student_overrides' must be an object")
    check_file_config(DistillConfig, {"data": ".", **fields}, f"--config {text}")
    return fields


def distill_cmd(args) -> int:
    from hyperpolicy.cli.options import check_run_out
    from hyperpolicy.distill.config import DistillConfig
    from hyperpolicy.distill.train import distill
    from hyperpolicy.runs.lock import check_folder
    from hyperpolicy.utils.dist import is_main

    out = Path(args.out)
    experts = "experts" in args.dagger_flags.values(args)
    check_folder(out, "DAgger run" if experts else "distillation run")  # an --out that is a file: before any work
    check_run_out(out)  # nor a dataset (its --data, say)
    if experts:
        from hyperpolicy.distill.dagger import dagger

        final = dagger(dagger_config(args), out)
        print(f"DAgger student written to {final} (also {out / 'student'})")
        return 0
    if args.resume:
        rd = RunDir(out)
        if not rd.exists():
            raise CLIError(f"--resume: {out} holds no run (no {rd.config_path.name})")
        if int(os.environ.get("RANK", "0")) == 0:  # before reading it: another writer is the likelier story
            from hyperpolicy.distill.train import WHAT
            from hyperpolicy.runs.lock import check_free

            check_free(rd.path, WHAT)
        if rd.never_checkpointed():  # a failed start: nothing to continue
            raise CLIError(f"--resume: {rd.no_checkpoint_message()}")
        cfg = DistillConfig.load(rd.config_path)
        check_resume_flags(args, cfg, rd)
    else:
        cfg = distill_config(args)
    distill(cfg, out, resume=args.resume, progress=progress_of(args))
    if is_main():
        print(f"run written to {out}")
    return 0


RESUME_FREE = ("data", "eval_robots", "heldout_robots")
"""DistillConfig flags that ``--resume`` does not compare with the run's config (paths, which may be spelled
differently; the run's own are used)."""


def check_resume_flags(args, cfg: DistillConfig, rd: RunDir) -> None:
    """Refuse a DistillConfig flag given with ``--resume`` whose value differs from the run's config (the run's
    settings come from its ``config.json``, never from flags; an equal value is fine), naming both values."""
    import json

    for name, value in args.config_flags.values(args).items():
        if name in RESUME_FREE:
            continue
        saved = getattr(cfg, name)
        plain = list(value) if isinstance(value, tuple) else value
        if plain != (list(saved) if isinstance(saved, tuple) else saved):
            raise CLIError(f"{args.config_flags.fields[name]} {json.dumps(plain)} conflicts with the run's config "
                           f"({name} = {json.dumps(saved)} in {rd.config_path}); with --resume the run's config is "
                           f"used")


def student_dir(path: str | Path) -> Path:
    """A distillation run, or the final student of a DAgger folder (``distill --experts``)."""
    path = Path(path)
    if (path / "dagger.json").exists():
        if not (path / "student").exists():
            raise CLIError(f"--run {path}: this DAgger run has no final student yet (rerun its distill --experts)")
        return path / "student"
    return path


def adapt_config(args):
    """The AdaptConfig of ``adapt``: its defaults < ``--config FILE`` (AdaptConfig fields; errors name the file
    and the field) < flags."""
    from hyperpolicy.distill.adapt import AdaptConfig
    from hyperpolicy.utils.config import ConfigFlagError, config_from_dict

    file = {}
    if args.config:
        file = config_file_fields(args.config, AdaptConfig, "adapt")
        check_file_config(AdaptConfig, file, f"--config {args.config}")
    try:
        return config_from_dict(AdaptConfig, {**file, **args.adapt_flags.values(args)}, "adapt")
    except (ConfigFlagError, TypeError, ValueError) as e:
        raise CLIError(str(e)) from e


def adapt_cmd(args) -> int:
    from hyperpolicy.distill.adapt import adapt
    from hyperpolicy.distill.train import load_student
    from hyperpolicy.runs.lock import check_folder

    check_folder(args.out, "adapt output folder")  # an --out that is a file: before any work
    cfg = adapt_config(args)
    if not Path(args.robot).is_file():
        raise CLIError(f"--robot {args.robot}: no such file")
    res = adapt(load_student(student_dir(args.run)), args.robot, args.out, cfg)
    print(f"{res['robot']}: zero-shot {res['zero_shot_return']:.1f} -> fine-tuned {res['final_return']:.1f}; "
          f"specialist written to {Path(args.out) / 'specialist.npz'}")
    return 0


def imitation_cmd(args) -> int:
    from hyperpolicy.cli.options import check_output_file
    from hyperpolicy.distill.evaluate import imitation_kl
    from hyperpolicy.distill.train import load_student
    from hyperpolicy.utils.io import atomic_write_json

    check_output_file(args.json, "--json")  # before the work, not after it
    res = imitation_kl(load_student(args.run), args.data)
    for name, kl in res["per_robot"].items():
        print(f"{name:<24} KL {kl:.5f}")
    print(f"{'mean':<24} KL {res['mean_kl']:.5f}")
    if args.json:
        atomic_write_json(args.json, {"run": str(args.run), "data": str(args.data), **res})
    return 0


def export_format(out: str | Path, fmt: str | None) -> str:
    """The format of ``export --out OUT [--format FMT]``: the suffix of OUT names it; ``--format`` must agree
    with a known suffix and is needed for any other name."""
    from hyperpolicy.distill.export import FORMATS

    suffix = Path(out).suffix.lower().lstrip(".")
    if suffix in FORMATS:
        if fmt is not None and fmt != suffix:
            raise CLIError(f"--format {fmt} does not match --out {out} (a .{suffix} file): drop --format or "
                           f"name the file .{fmt}")
        return suffix
    if fmt is None:
        raise CLIError(f"--out {out}: cannot tell the format from the name; end it in "
                       f"{', '.join('.' + f for f in FORMATS)} or pass --format")
    return fmt


def export_cmd(args) -> int:
    from hyperpolicy.cli.options import check_output_file
    from hyperpolicy.distill.export import export
    from hyperpolicy.distill.train import load_student

    fmt = export_format(args.out, args.format)  # before any work
    check_output_file(args.out, "--out")
    if Path(args.out).exists() and not args.force:
        raise CLIError(f"--out {args.out}: exists; pass --force to replace it")
    run = load_student(args.run)
    path, meta = export(run, args.robot, args.out, fmt)
    print(f"wrote {path}: specialist for '{meta['robot']}' ({meta['num_limbs']} limbs, "
          f"{len(meta['actuator_names'])} actuators, base MLP {meta['hidden']}), generated in "
          f"{meta['generation_seconds'] * 1e3:.1f} ms")
    return 0
