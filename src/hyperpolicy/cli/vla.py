"""``hyperpolicy vla``: vision-language-action policies (HyperVLA, the monolithic VLA, the base policy alone, and
LoRA adaptation of a pretrained monolithic VLA: HyperLoRA, MT-LoRA, ST-LoRA).

    hyperpolicy vla train --policy hypervla --data DEMOS --out RUN [--preset cpu|thesis] [flags]
    hyperpolicy vla train --policy hyperlora --pretrained MONOLITHIC_RUN --data DEMOS --out RUN   (adaptation)
    torchrun --nproc_per_node=2 -m hyperpolicy vla train ...           (DDP, gloo on CPU)
    hyperpolicy vla train --out RUN --resume [--steps N]               (continue; --steps extends the run)
    hyperpolicy vla eval --run RUN --tasks mt10 --episodes-per-task 5 --json OUT [--seed 1000] [--workers W]
        [--videos N] [--eval-info FILE]    (OUT's folder also gets LeRobot's eval_info.json and videos/)
    hyperpolicy vla export --run RUN --instruction "..." --image first.png --format onnx --out SPECIALIST.onnx
    hyperpolicy vla pretrain-vision --data DEMOS [DEMOS ...] --out ENCODER_DIR [--probe HELD_OUT_DEMOS]
    hyperpolicy vla probe-vision --encoder ENCODER_DIR --data HELD_OUT_DEMOS [--json OUT]
"""

from __future__ import annotations

import json
from pathlib import Path

from hyperpolicy.cli import CLIError
from hyperpolicy.cli.options import check_run_out
from hyperpolicy.cli.train import CONFIG_HELP, config_file_fields, json_arg
from hyperpolicy.runs.layout import RunDir
from hyperpolicy.utils.config import json_plain, json_show

PATH_FIELDS = ("data", "pretrained", "init_from")
"""Training fields that name folders: stored absolute, so that ``--resume`` (and ``--pretrained``/``--init-from`` of a
later run) finds them from any working directory."""
EXTENDABLE = ("steps",)
"""Training fields that ``--resume`` may change: the budget (the rsqrt schedule does not depend on it)."""
CHEAP = ("progress", "log_every", "checkpoint_every", "keep_checkpoints")
"""Fields that do not change what is trained; ``--resume`` takes them from the command line if given."""


def register(subparsers) -> None:
    from hyperpolicy.utils.config import add_config_flags, field_docs
    from hyperpolicy.utils.precision import PRECISIONS
    from hyperpolicy.vla.evaluate import ACTION_MODES, VLAEvalConfig
    from hyperpolicy.vla.policies import POLICIES, PRESET_NAMES
    from hyperpolicy.vla.train import TRAIN_PRESETS, VLATrainConfig

    group = subparsers.add_parser("vla", help="vision-language-action policies: {subcommands}")
    sub = group.add_subparsers(dest="vla_command", metavar="SUBCOMMAND", required=True)

    p = sub.add_parser("train", help="behaviour cloning of a VLA policy on demonstrations (torchrun for DDP)",
                       description="Every field of the training config and of the --policy's config has a flag "
                                   "(help: the field's docstring). Precedence: --preset < --config FILE < "
                                   "--policy-config JSON < flag.")
    p.add_argument("--config", default=None, metavar="FILE", help=CONFIG_HELP)
    docs = field_docs(VLATrainConfig)
    presets = ", ".join(f"{k} = {v['steps']:,} x {v['batch_size']}" for k, v in TRAIN_PRESETS.items())
    train_flags = add_config_flags(p, VLATrainConfig, exclude=("policy_overrides",), extra={
        "data": {"required": False, "metavar": "DIR", "help": docs["data"] + " (required unless --resume)"},
        "policy": {"choices": sorted(POLICIES)},
        "precision": {"choices": list(PRECISIONS)},
        "preset": {"choices": list(PRESET_NAMES), "help": docs["preset"] + f" (steps x batch: {presets}; "
                                                                            f"default cpu)"},
        **{k: {"help": docs[k] + " (default: the --preset's)"} for k in ("steps", "batch_size", "warmup_steps")},
    })
    policy_flags = add_config_flags(p, {k: c.config_class for k, c in POLICIES.items()}, option="policy",
                                    title="policy (the --policy's config; state/action widths come from the data)",
                                    exclude=("state_dim", "action_dim", "base", "base_sha256"),
                                    default_note="the --preset's")
    p.add_argument("--policy-config", default=None, help="JSON object of policy config fields")
    p.add_argument("--out", required=True, help="run directory (new, or the run to --resume)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last intact checkpoint, with its saved config (only "
                        "--steps may change, to extend it)")
    p.set_defaults(func=train_cmd, train_flags=train_flags, policy_flags=policy_flags)

    e = sub.add_parser("eval", help="closed-loop Meta-World episodes of a VLA run: success per task",
                       description="Seen tasks from new seeds (MT1 seed --seed; the demonstrations used 0), "
                                   "optionally with paraphrased or user-supplied instructions; env worker "
                                   "processes in parallel.")
    eval_flags = add_config_flags(e, VLAEvalConfig, exclude=("instructions", "progress"), extra={
        "tasks": {"nargs": None, "type": str, "metavar": "mt10|TASK,TASK",
                  "help": "Meta-World tasks: mt10, mt50 or comma-separated v3 names (default: mt10)"},
        "action_mode": {"choices": list(ACTION_MODES)},
    })
    e.add_argument("--run", required=True, help="VLA run directory (hyperpolicy vla train)")
    e.add_argument("--instructions", default=None, metavar="FILE.json",
                   help="JSON object task -> instruction: evaluate with these sentences instead of the canonical ones")
    e.add_argument("--json", default=None, metavar="OUT", help="write the results here (and LeRobot's "
                                                                "eval_info.json next to them)")
    e.add_argument("--eval-info", default=None, metavar="FILE.json",
                   help="write LeRobot's eval_info.json here (per_episode, aggregated, video_paths; default: "
                        "eval_info.json next to --json)")
    e.add_argument("--videos", type=int, default=0, metavar="N",
                   help="record the first N episodes of every task as MP4 videos, in videos/ next to eval_info.json "
                        "(<task>/eval_episode_<e>.mp4; default 0)")
    e.add_argument("--gif", default=None, metavar="FILE.gif",
                   help="also record the first episode of every task (the same episodes as the evaluation's first) "
                        "as one GIF, 5 tasks per row, each tile framed green (success) or red when it ends")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=eval_cmd, eval_flags=eval_flags)

    x = sub.add_parser("export", help="one episode's HyperVLA specialist (vision encoder + generated head) as one "
                                      "ONNX file that runs under onnxruntime without torch",
                       description="Calls the hypernetwork once on --instruction and the episode's first frame "
                                   "(--image) and writes the specialist it generated, with the shared vision encoder "
                                   "and the normalisation, as one ONNX graph: (image (H, W, 3) uint8, state (S,)) -> "
                                   "actions (K, A). The file is written only after onnxruntime reproduced torch's "
                                   "actions on the first frame. Run it with hyperpolicy.runtime.VLASpecialist "
                                   "(examples/run_vla_specialist.py drives a Meta-World episode).")
    x.add_argument("--run", required=True, help="HyperVLA run directory (hyperpolicy vla train --policy hypervla)")
    x.add_argument("--instruction", required=True, help="the episode's instruction (any sentence)")
    x.add_argument("--image", required=True, metavar="FIRST_FRAME",
                   help="the episode's first frame: PNG/JPEG (RGB, the run's image size) or .npy (H, W, 3) uint8; "
                        "for an obs 'state' run, a .npy of the environment state")
    x.add_argument("--format", default="onnx", choices=["onnx"], help="output format (default %(default)s)")
    x.add_argument("--out", required=True, metavar="FILE.onnx", help="the specialist file to write")
    x.add_argument("--checkpoint", default=None, help="checkpoint name in RUN/checkpoints (default: newest intact)")
    x.add_argument("--force", action="store_true", help="replace --out if it exists (it is replaced atomically, "
                                                        "only once the new file is verified)")
    x.set_defaults(func=export_cmd)
    register_pretrain_vision(sub)


def train_config(args):
    """The VLATrainConfig of a new run's command line: --preset < --config FILE < --policy-config < flags. A
    --config file holds VLATrainConfig fields, e.g. a VLA run's own ``config.json`` (its ``kind`` must be ``vla``;
    the derived ``policy_config`` and ``env`` are dropped)."""
    from hyperpolicy.utils.config import ConfigFlagError, check_dict_types
    from hyperpolicy.vla.train import VLATrainConfig

    file = config_file_fields(args.config, VLATrainConfig, "vla", ("policy_config", "env")) if args.config else {}
    try:
        check_dict_types(VLATrainConfig, file, f"--config {args.config}")
        if not isinstance(file.get("policy_overrides", {}), dict):
            raise ValueError(f"--config {args.config}: field 'policy_overrides' must be an object")
    except ValueError as e:
        raise CLIError(str(e)) from e
    flags = args.train_flags.values(args)
    check_finite(flags, args.train_flags)
    fields = {**{k: v for k, v in file.items() if k != "policy_overrides"}, **flags}
    if "data" not in fields:
        raise CLIError("--data is required (unless --resume, or a --config file gives it)")
    policy = fields.get("policy", "hypervla")
    try:
        given, flagged = json_arg(args.policy_config, "--policy-config"), args.policy_flags.values(args, policy)
    except ConfigFlagError as e:
        raise CLIError(str(e)) from e
    check_finite(given, what="--policy-config")
    check_finite(flagged, args.policy_flags)  # (a --config file's NaN is named by read_config_file)
    overrides = {**file.get("policy_overrides", {}), **given, **flagged}
    for name in PATH_FIELDS:
        if fields.get(name) is not None:
            fields[name] = str(Path(fields[name]).expanduser().resolve())
    if overrides.get("vision_dir"):  # a folder: stored resolved, so that --resume works from another folder
        overrides["vision_dir"] = str(Path(overrides["vision_dir"]).expanduser().resolve())
    return VLATrainConfig.preset_config(fields.pop("preset", "cpu"), **fields, policy_overrides=overrides)


def check_finite(values: dict, flags=None, what: str | None = None) -> None:
    """``CLIError`` naming the flag (of ``flags``, a ``ConfigFlags``) or the option ``what`` (a JSON object's), and
    the field, of the first NaN or infinite number in ``values`` (field -> value): ``--text-noise nan`` is named as
    itself, not as the ``policy_overrides`` it lands in."""
    from hyperpolicy.utils.config import non_finite

    for name, value in values.items():
        bad = non_finite(value)
        if bad is not None:
            where = flags.fields[name] if flags is not None else what
            raise CLIError(f"{where}: field '{name}' must be a finite number, got {bad}")


def resume_data(args, rd: RunDir, saved: str) -> str | None:
    """The dataset path a resumed run reads: None to keep the saved one, or the absolute path to store instead. The
    saved path is resolved from here when relative (runs of older versions stored it as typed); ``--data`` may name
    the dataset again (the same folder), or its new place when the saved one holds no dataset any more."""
    from hyperpolicy.data.lerobot import INFO_PATH

    saved_path = Path(saved).expanduser()
    saved_ok = (saved_path / INFO_PATH).is_file()
    given = args.train_flags.values(args).get("data")
    if given is None:
        if not saved_ok:
            how = (f"a relative path, resolved from the working directory {Path.cwd()}" if not saved_path.is_absolute()
                   else "no dataset there now")
            raise CLIError(f"{rd.config_path}: data: {saved!r} holds no dataset ({how}); run from the folder the run "
                           f"was started in, or pass --data with the dataset's path")
        return None if saved_path.is_absolute() else str(saved_path.resolve())
    given_path = Path(given).expanduser().resolve()
    if saved_ok and given_path != saved_path.resolve():
        raise CLIError(f"--data {given} conflicts with the run's config (data = {saved!r} in {rd.config_path}); "
                       f"with --resume the run's dataset is used")
    if not (given_path / INFO_PATH).is_file():
        raise CLIError(f"--data {given}: holds no dataset (no {INFO_PATH})")
    return str(given_path)


def resume_config(args, rd: RunDir):
    """The saved config of the run to resume; a flag that differs from it is refused naming both values, except
    ``--steps`` (extends the run) and the logging fields."""
    import dataclasses

    from hyperpolicy.utils.config import ConfigFlagError
    from hyperpolicy.utils.dist import dist_info
    from hyperpolicy.vla.train import saved_config

    cfg = saved_config(rd)
    state = rd.last_state() or {}
    world = dist_info()[1]
    if int(state.get("world_size", 1)) != world:
        raise CLIError(f"--resume: the last checkpoint of {rd.path} was written by {state['world_size']} ranks; "
                       f"resume it with as many (not {world}): the batches would be split differently")
    saved_policy = rd.read_config().get("policy_config", {})
    try:
        given, flagged = json_arg(args.policy_config, "--policy-config"), args.policy_flags.values(args, cfg.policy)
    except ConfigFlagError as e:
        raise CLIError(str(e)) from e
    check_finite(args.train_flags.values(args), args.train_flags)
    check_finite(given, what="--policy-config")
    check_finite(flagged, args.policy_flags)
    policy_given = {**given, **flagged}
    changes = {}
    data = resume_data(args, rd, cfg.data)
    if data is not None:
        changes["data"] = data
    for name, value in args.train_flags.values(args).items():
        saved = getattr(cfg, name)
        if name == "data":
            continue  # resume_data
        if name in EXTENDABLE or name in CHEAP:
            changes[name] = value
        elif json_plain(value) != json_plain(saved):
            raise CLIError(f"{args.train_flags.fields[name]} {json_show(value)} conflicts with the run's "
                           f"config ({name} = {json_show(saved)} in {rd.config_path}); with --resume the "
                           f"run's config is used (only --steps may change, to extend the run)")
    for name, value in policy_given.items():
        if name not in saved_policy or json_plain(value) != json_plain(saved_policy[name]):
            raise CLIError(f"policy field '{name}' = {json_show(value)} conflicts with the run's policy "
                           f"config in {rd.config_path}; the architecture comes from the run")
    if changes:
        if changes.get("steps", cfg.steps) < int(state.get("step", 0)):
            raise CLIError(f"--steps {changes['steps']}: the run has already trained {state['step']} steps")
        try:
            cfg = dataclasses.replace(cfg, **changes)
        except (TypeError, ValueError) as e:
            raise CLIError(str(e)) from e
    return cfg


def train_cmd(args) -> int:
    from hyperpolicy.runs.lock import check_free
    from hyperpolicy.utils.dist import init_distributed, is_main, shutdown_distributed
    from hyperpolicy.vla.train import RESUME_CHANGES, WHAT, train

    out = Path(args.out)
    check_run_out(out)  # before anything is written
    started = init_distributed()  # under torchrun: rank 0 alone changes the run (in train)
    changes = None
    try:
        if args.resume:
            if args.config is not None:
                raise CLIError(f"--config {args.config} defines a new run; with --resume the run's own config "
                               f"is used")
            rd = RunDir(out)
            if not rd.exists():
                raise CLIError(f"--resume: {out} holds no run (no {rd.config_path.name})")
            if is_main():  # before reading it: another writer is the likelier story (rank 0 alone probes the lock)
                check_free(rd.path, WHAT)
            if rd.never_checkpointed():
                raise CLIError(f"--resume: {rd.no_checkpoint_message()}")
            cfg = resume_config(args, rd)
            # written to config.json by train only once the run's policy is built and its checkpoint loaded: a
            # resume that fails (a changed architecture, every checkpoint corrupt) leaves the run as it was
            changes = {k: getattr(cfg, k) for k in RESUME_CHANGES}
        else:
            cfg = train_config(args)
        train(cfg, out, resume=args.resume, resume_changes=changes)
    finally:
        shutdown_distributed(started)
    if is_main():
        print(f"run written to {out}")
    return 0


def read_instructions(path: str) -> dict[str, str]:
    """``--instructions FILE.json``: a JSON object Meta-World task -> instruction; unknown tasks are named."""
    from hyperpolicy.envs.manipulation import INSTRUCTIONS

    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CLIError(f"--instructions {p}: not a readable JSON file ({e})") from e
    if not isinstance(data, dict) or not all(isinstance(v, str) and v.strip() for v in data.values()):
        raise CLIError(f"--instructions {p}: expected a JSON object of task -> non-empty instruction")
    unknown = sorted(k for k in data if k not in INSTRUCTIONS)
    if unknown:
        raise CLIError(f"--instructions {p}: unknown Meta-World task(s) {unknown} (expected v3 names such as "
                       f"'reach-v3')")
    return data


def eval_cmd(args) -> int:
    from hyperpolicy.cli.options import check_output_file
    from hyperpolicy.utils.io import atomic_write_json
    from hyperpolicy.vla.evaluate import VLAEvalConfig, evaluate_vla, lerobot_eval_info

    check_output_file(args.json, "--json")  # before the episodes, not after them
    check_output_file(args.gif, "--gif")
    eval_info = args.eval_info or (str(Path(args.json).parent / "eval_info.json") if args.json else None)
    check_output_file(eval_info, "--eval-info" if args.eval_info else "--json (its eval_info.json)")
    if args.gif and Path(args.gif).suffix.lower() != ".gif":
        raise CLIError(f"--gif {args.gif}: expected a .gif file name")
    videos_dir = None
    if args.videos < 0:
        raise CLIError(f"--videos: expected a number of episodes >= 0, got {args.videos}")
    if args.videos:
        if eval_info is None:
            raise CLIError("--videos: the videos go next to eval_info.json; pass --json or --eval-info")
        videos_dir = Path(eval_info).parent / "videos"
        if videos_dir.exists() and not videos_dir.is_dir():
            raise CLIError(f"--videos: {videos_dir} is a file, not a directory")
    fields = args.eval_flags.values(args)
    if args.instructions:
        fields["instructions"] = read_instructions(args.instructions)
        fields.setdefault("tasks", ",".join(fields["instructions"]))
    try:
        cfg = VLAEvalConfig.from_dict({**fields, "progress": not args.no_progress})
    except ValueError as e:
        raise CLIError(str(e)) from e
    res = evaluate_vla(args.run, cfg, videos=args.videos, videos_dir=videos_dir)
    width = max(len(t) for t in res["tasks"])
    for task, r in res["tasks"].items():
        print(f"{task:<{width}}  success {r['success']:.2f} ({sum(r['successes'])}/{r['episodes']})"
              f"{'' if r['seen'] else '  (not in the training data)'}")
    print(f"{'mean':<{width}}  success {res['mean_success']:.2f}   ({res['instruction_source']} instructions, "
          f"seed {res['seed']}, action {res['action_mode']}, {res['seconds']:.0f} s)")
    if args.json:
        atomic_write_json(args.json, res)
    if eval_info:
        atomic_write_json(eval_info, lerobot_eval_info(res))
        videos = f", {args.videos} video(s) per task in {videos_dir}" if args.videos else ""
        print(f"LeRobot eval_info.json written to {eval_info}{videos}")
    if args.gif:
        from hyperpolicy.utils.animation import write_animation
        from hyperpolicy.vla.evaluate import rollout_frames
        from hyperpolicy.vla.train import load_vla_run

        frames, episodes = rollout_frames(load_vla_run(args.run, cfg.checkpoint), cfg)
        write_animation(frames, args.gif, fps=20.0)  # every 4th step of Meta-World's 80 Hz control: real time
        print(f"rollout GIF written to {args.gif}: {len(episodes)} episodes, "
              f"{sum(e['success'] for e in episodes)} successes")
    return 0


def export_cmd(args) -> int:
    from hyperpolicy.cli.options import check_output_file
    from hyperpolicy.runs.layout import RunDir
    from hyperpolicy.vla.export import ExportError, check_exportable, export_specialist, read_first_frame
    from hyperpolicy.vla.train import load_vla_run

    check_output_file(args.out, "--out")
    if Path(args.out).exists() and not args.force:
        raise CLIError(f"--out {args.out}: exists; pass --force to replace it")
    if not args.instruction.strip():
        raise CLIError("--instruction: expected a non-empty sentence")
    if not RunDir(args.run).exists():
        raise CLIError(f"--run {args.run}: holds no run (no config.json)")
    run = load_vla_run(args.run, args.checkpoint)
    try:
        check_exportable(run)
        pc = run.policy.config
        frame = read_first_frame(args.image, getattr(pc, "obs", "image"), int(pc.image_size),
                                 int(getattr(pc, "env_state_dim", 0)))
        meta = export_specialist(run, args.instruction, frame, args.out, args.format)
    except ExportError as e:
        raise CLIError(str(e)) from e
    print(f"specialist written to {args.out}: {meta['generated_params']:,} generated parameters + the vision "
          f"encoder, step {meta['step']}, {meta['chunk_size']} actions per call; onnxruntime vs torch on the first "
          f"frame: max |diff| {meta['max_abs_diff_vs_torch']:.2g}")
    return 0


# --- pretrain-vision / probe-vision (issue 25: the pretrained Meta-World vision encoder) ----------------------------

def register_pretrain_vision(sub) -> None:
    from hyperpolicy.utils.config import add_config_flags
    from hyperpolicy.vla.pretrain import FEATURES, VisionPretrainConfig

    p = sub.add_parser("pretrain-vision", help="pretrain the VLA vision encoder on the training demos' frames "
                                               "(regressing their simulator state): a folder for --vision-dir",
                       description="Trains the policies' vision encoder (--vision cnn|vit, same architecture fields) "
                                   "to regress observation.environment_state (object, goal and hand positions) from "
                                   "the frames of --data; datasets with adaptation/unseen tasks of the task split are "
                                   "refused. Writes ENCODER_DIR (model.safetensors + config.json) atomically; load it "
                                   "in any VLA policy with --vision-dir ENCODER_DIR.")
    flags = add_config_flags(p, VisionPretrainConfig, extra={
        "data": {"nargs": "+", "metavar": "DIR", "required": False,
                 "help": "Training datasets (LeRobot v3.0 folders with a camera and observation.environment_state). "
                         "Required, unless the --config file gives them."},
        "vision": {"choices": ["cnn", "vit"]}})
    p.add_argument("--config", default=None, metavar="FILE",
                   help="config file (json|yaml|yml) of VisionPretrainConfig fields, or an ENCODER_DIR/config.json of "
                        "this command to pretrain the same encoder again (its recorded settings and datasets); flags "
                        "override it; an unknown key is refused")
    p.add_argument("--out", required=True, metavar="ENCODER_DIR", help="the encoder folder to write (must not exist)")
    p.add_argument("--probe", nargs="+", default=None, metavar="DIR",
                   help="after training, probe the frozen encoder (and a random one) on these datasets' episodes "
                        "whose layouts it never saw; the result goes to ENCODER_DIR/probe.json")
    p.set_defaults(func=pretrain_vision_cmd, pv_flags=flags)

    q = sub.add_parser("probe-vision", help="linear probe of a frozen vision encoder: object/goal/hand xyz on "
                                            "layouts it never saw (R^2, error in cm)",
                       description="Ridge regression (closed form, CV over episodes) from the frozen features to the "
                                   "object, goal and hand xyz, fitted on alternate episodes of each task and scored "
                                   "on the others; episodes with a layout (task, variant) the encoder was trained on "
                                   "are left out.")
    q.add_argument("--encoder", required=True, metavar="ENCODER_DIR", help="folder of hyperpolicy vla pretrain-vision")
    q.add_argument("--data", required=True, nargs="+", metavar="DIR", help="held-out datasets (new seeds)")
    q.add_argument("--features", default="both", choices=[*FEATURES, "both"],
                   help="pooled feature, flattened tokens, or both (default %(default)s)")
    q.add_argument("--random-baseline", action="store_true",
                   help="also probe a randomly initialised encoder of the same architecture")
    q.add_argument("--json", default=None, metavar="OUT", help="write the result here")
    q.set_defaults(func=probe_vision_cmd)


def pretrain_vision_config(args):
    """The VisionPretrainConfig of ``pretrain-vision``: its defaults < ``--config FILE`` < flags."""
    from hyperpolicy.utils.config import ConfigFlagError
    from hyperpolicy.vla.pretrain import VisionPretrainConfig

    file = pretrain_config_file(args.config) if args.config else {}
    fields = {**file, **args.pv_flags.values(args)}
    if "data" not in fields:
        raise CLIError("--data is required (unless a --config file gives it)")
    try:
        return VisionPretrainConfig.from_dict(fields)
    except (ConfigFlagError, TypeError, ValueError) as e:
        raise CLIError(str(e)) from e


def pretrain_config_file(path: str) -> dict:
    """The VisionPretrainConfig fields of ``pretrain-vision --config FILE``: a file of its fields, or an encoder
    folder's own ``config.json`` (its ``pretraining`` record: the settings in ``config`` and the datasets' paths
    in ``data``). A malformed file, an unknown key, a wrong type or a value out of range is a command-line error
    naming the file (and the field)."""
    import dataclasses

    from hyperpolicy.cli.train import check_file_config
    from hyperpolicy.utils.config import read_config_file
    from hyperpolicy.vla.pretrain import VisionPretrainConfig

    where = f"--config {path}"
    try:
        data = read_config_file(path)
    except ValueError as e:
        raise CLIError(str(e)) from e
    record = data.get("pretraining")
    if isinstance(record, dict) and isinstance(record.get("config"), dict):  # ENCODER_DIR/config.json
        sources = record.get("data")
        if not (isinstance(sources, list) and all(isinstance(s, dict) and isinstance(s.get("path"), str)
                                                  for s in sources)):
            raise CLIError(f"{where}: field 'pretraining.data' must be a list of {{\"path\": ...}} objects")
        data = {**record["config"], "data": [s["path"] for s in sources]}
    valid = {f.name for f in dataclasses.fields(VisionPretrainConfig)}
    unknown = sorted(set(data) - valid)
    if unknown:
        raise CLIError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(valid)}")
    check_file_config(VisionPretrainConfig, {"data": ["."], **data}, where)
    return data


def pretrain_vision_cmd(args) -> int:
    from hyperpolicy.vla.pretrain import pretrain_vision

    if Path(args.out).exists():
        raise CLIError(f"--out {args.out}: exists; choose a new folder")
    check_run_out(Path(args.out))
    cfg = pretrain_vision_config(args)
    pretrain_vision(cfg, args.out, probe=args.probe or ())
    return 0


def probe_vision_cmd(args) -> int:
    from hyperpolicy.cli.options import check_output_file
    from hyperpolicy.utils.io import atomic_write_json
    from hyperpolicy.vla.pretrain import FEATURES, probe_encoder

    check_output_file(args.json, "--json")
    features = FEATURES if args.features == "both" else (args.features,)
    res = probe_encoder(args.encoder, args.data, features=features, random_seed=0 if args.random_baseline else None)
    if args.json:
        atomic_write_json(args.json, res)
    return 0
