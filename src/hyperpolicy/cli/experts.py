"""``hyperpolicy experts``: one single-robot PPO expert per robot of a pool (distill/experts.py).

    hyperpolicy experts train --robots POOL --steps-per-robot N --out DIR [--jobs 2] [--backend ray --address A]
                              [--config FILE.json|yaml]   (ExpertsConfig fields, or an OUT/experts.json; flags win)
    hyperpolicy experts report --out DIR
"""

from __future__ import annotations

from pathlib import Path

from hyperpolicy.cli import CLIError
from hyperpolicy.cli.options import positive_int


def register(sub) -> None:
    from hyperpolicy.distill.experts import ExpertsConfig
    from hyperpolicy.utils.config import add_config_flags

    group = sub.add_parser("experts", help="single-robot PPO experts, one per robot: {subcommands}")
    gsub = group.add_subparsers(dest="experts_command", metavar="SUBCOMMAND", required=True)
    p = gsub.add_parser("train", help="train (or resume) the expert of every robot of a pool",
                        description="A finished expert is skipped, a killed one resumes from its last checkpoint; "
                                    "a rerun with other settings than OUT/experts.json is refused.")
    p.add_argument("--robots", required=True, metavar="POOL", help="robot set, folder of XMLs or one XML")
    p.add_argument("--out", required=True, metavar="DIR", help="experts folder (created, or continued)")
    p.add_argument("--jobs", type=positive_int, default=1,
                   help="experts trained at once, one core each (default 1; at most the usable cores, locally)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local processes, or Ray tasks of one CPU each (pip install 'hyperpolicy[ray]'); with Ray, "
                        "--out must be on storage that every node sees")
    p.add_argument("--address", default=None,
                   help="with --backend ray: the cluster's address (default: start a local Ray of --jobs CPUs)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="config file (json|yaml|yml) of ExpertsConfig fields, e.g. an experts folder's own "
                        "OUT/experts.json to train the same experts elsewhere; flags override it; an unknown key is "
                        "refused")
    p.set_defaults(func=train_cmd, config_flags=add_config_flags(p, ExpertsConfig, title="experts (ExpertsConfig)"))

    r = gsub.add_parser("report", help="rewrite OUT/report.{json,md,png} from the finished experts")
    r.add_argument("--out", required=True, metavar="DIR")
    r.set_defaults(func=report_cmd)


def train_cmd(args) -> int:
    from hyperpolicy.cli.options import check_run_out
    from hyperpolicy.distill.experts import train_experts
    from hyperpolicy.runs.lock import check_folder
    from hyperpolicy.utils.machine import usable_cores

    if args.address is not None and args.backend != "ray":
        raise CLIError("--address is for --backend ray")
    if args.backend == "local" and args.jobs > usable_cores():
        raise CLIError(f"--jobs {args.jobs}: this machine has {usable_cores()} usable cores (one per expert)")
    check_folder(args.out, "experts folder")  # an --out that is a file: before any work
    check_run_out(args.out)  # nor a dataset
    cfg = experts_config(args)
    rows = train_experts(args.robots, args.out, cfg, jobs=args.jobs, backend=args.backend, address=args.address)
    failed = [r["robot"] for r in rows if r.get("status") != "ok"]
    print(f"report: {Path(args.out) / 'report.md'}")
    if failed:
        print(f"{len(failed)} expert(s) failed: {', '.join(failed)} (rerun to retry them)")
        return 1
    return 0


def experts_config(args):
    """The ExpertsConfig of ``experts train``: its defaults < ``--config FILE`` < flags."""
    from hyperpolicy.distill.experts import ExpertsConfig
    from hyperpolicy.utils.config import ConfigFlagError, config_from_dict

    file = config_file(args.config) if args.config else {}
    try:
        return config_from_dict(ExpertsConfig, {**file, **args.config_flags.values(args)}, "experts")
    except (ConfigFlagError, TypeError, ValueError) as e:
        raise CLIError(str(e)) from e


def config_file(path: str) -> dict:
    """The ExpertsConfig fields of ``experts train --config FILE``: a file of its fields, or an experts folder's
    own ``experts.json`` (``{"kind": "expert", "config": {...}}``). A malformed file, another kind, an unknown key,
    a wrong type or a value out of range is a command-line error naming the file (and the field)."""
    import dataclasses

    from hyperpolicy.cli.train import check_file_config
    from hyperpolicy.distill.experts import KIND, ExpertsConfig
    from hyperpolicy.utils.config import read_config_file

    where = f"--config {path}"
    try:
        data = read_config_file(path)
    except ValueError as e:
        raise CLIError(str(e)) from e
    if "kind" in data:
        if data["kind"] != KIND:
            raise CLIError(f"{where}: the config of a '{data['kind']}' run (field 'kind'); this command trains "
                           f"'{KIND}' runs")
        data = {k: v for k, v in data.items() if k != "kind"}
        if set(data) == {"config"} and isinstance(data["config"], dict):  # an OUT/experts.json
            data = data["config"]
    valid = {f.name for f in dataclasses.fields(ExpertsConfig)}
    unknown = sorted(set(data) - valid)
    if unknown:
        raise CLIError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(valid)}")
    if not isinstance(data.get("task_overrides", {}), dict):
        raise CLIError(f"{where}: field 'task_overrides' must be an object, got {data['task_overrides']!r}")
    check_file_config(ExpertsConfig, data, where)
    return data


def report_cmd(args) -> int:
    from hyperpolicy.distill.experts import read_result, read_settings, write_report

    out = Path(args.out)
    cfg = read_settings(out)
    names = sorted(p.stem for p in (out / "results").glob("*.json")) if (out / "results").is_dir() else []
    if not names:
        raise CLIError(f"{out}: no finished experts (no results/*.json)")
    payload = write_report(out, [read_result(out, n) for n in names], cfg)
    s = payload["summary"]
    print(f"{s['ok']} of {s['robots']} experts: median return {s['median_return']}, written to {out / 'report.md'}")
    return 0
