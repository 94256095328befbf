"""``hyperpolicy train`` and ``hyperpolicy eval``: PPO runs of the morphology-control policies."""

from __future__ import annotations

import json
from pathlib import Path

from hyperpolicy.cli import CLIError


def robot_files(path: str | Path) -> list[str]:
    """Robot MJCF files of a robot set (``DIR/xml/*.xml``), a folder of XMLs, or one file."""
    p = Path(path)
    if p.is_file():
        return [str(p)]
    for d in (p / "xml", p):
        files = sorted(d.glob("*.xml")) if d.is_dir() else []
        if files:
            return [str(f) for f in files]
    raise CLIError(f"{p}: no robot MJCF files (expected DIR/xml/*.xml, DIR/*.xml or a file)")


def _json_arg(text: str | None, what: str) -> dict:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise CLIError(f"{what}: not valid JSON ({e})") from e
    if not isinstance(value, dict):
        raise CLIError(f"{what}: expected a JSON object")
    return value


def register(sub) -> None:
    from hyperpolicy.envs.locomotion.tasks import list_tasks
    from hyperpolicy.policies import POLICIES, PRESETS

    p = sub.add_parser("train", help="train a morphology-control policy with PPO")
    p.add_argument("--policy", choices=sorted(POLICIES), default=None, help="required unless --resume")
    p.add_argument("--task", choices=list_tasks(), default="flat")
    p.add_argument("--robots", default=None,
                   help="robot set dir (xml/ + metadata/), folder of XMLs or a file; required unless --resume")
    p.add_argument("--preset", choices=PRESETS, default="cpu", help="model size preset (default %(default)s)")
    p.add_argument("--ppo-preset", choices=("cpu", "thesis"), default=None,
                   help="PPO schedule: 'thesis' = the reference run for the task (32 x 2560 steps per iteration, "
                        "100M/200M steps; for GPU machines), 'cpu' = sized for 2 cores (default: --preset)")
    p.add_argument("--total-steps", type=int, default=None, help="env steps (default: the PPO preset's)")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--rollout-steps", type=int, default=None)
    p.add_argument("--target-kl", type=float, default=None,
                   help="KL early stopping threshold (preset: 0.05 flat, 0.03 others; MLPs: none)")
    p.add_argument("--fa", choices=("on", "off"), default=None, help="ModuMorph fixed attention")
    p.add_argument("--hn", choices=("on", "off"), default=None, help="ModuMorph hypernetwork layers")
    p.add_argument("--policy-config", default=None, help='JSON object of policy config overrides')
    p.add_argument("--task-config", default=None, help='JSON object of task config overrides')
    p.add_argument("--ppo-config", default=None, help='JSON object of PPO config overrides')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.set_defaults(func=train_cmd)

    e = sub.add_parser("eval", help="evaluate a trained run per robot")
    e.add_argument("--run", required=True)
    e.add_argument("--robots", required=True)
    e.add_argument("--episodes", type=int, default=2)
    e.add_argument("--deterministic", action="store_true", help="use the action mean")
    e.add_argument("--task", default=None, help="evaluate on another task than the run's")
    e.add_argument("--json", default=None, help="write the results here")
    e.set_defaults(func=eval_cmd)

    k = sub.add_parser("pack-run", help="weights-only copy of a trained run to ship (no optimizer state)")
    k.add_argument("--run", required=True)
    k.add_argument("--out", required=True, help="output directory (must not exist)")
    k.add_argument("--command", default=None, help="the command that trained the run, recorded in the summary")
    k.set_defaults(func=pack_cmd)


def train_cmd(args) -> int:
    from hyperpolicy.policies.base import from_dict
    from hyperpolicy.rl.config import PPO_PRESETS, PPOConfig, TrainConfig
    from hyperpolicy.rl.ppo import train

    out = Path(args.out)
    if args.resume:
        cfg = TrainConfig.load(out / "config.json") if (out / "config.json").exists() else None
        if cfg is None:
            raise CLIError(f"--resume: {out} holds no run (no config.json)")
    else:
        missing = [flag for flag in ("--policy", "--robots") if getattr(args, flag[2:]) is None]
        if missing:
            raise CLIError(f"{' and '.join(missing)} {'is' if len(missing) == 1 else 'are'} required (unless --resume)")
        overrides = _json_arg(args.policy_config, "--policy-config")
        for flag in ("fa", "hn"):
            if getattr(args, flag) is not None:
                if args.policy != "modumorph":
                    raise CLIError(f"--{flag} applies to --policy modumorph only")
                overrides[flag] = getattr(args, flag) == "on"
        base = PPO_PRESETS[args.ppo_preset or args.preset](args.task).__dict__
        if args.policy in ("mlp", "multi_robot_mlp"):
            base = {**base, "target_kl": None}  # KL early stopping is part of MetaMorph*/ModuMorph
        flags = {"total_steps": args.total_steps, "num_envs": args.num_envs, "rollout_steps": args.rollout_steps,
                 "target_kl": args.target_kl}
        ppo = {**base, **{k: v for k, v in flags.items() if v is not None},
               **_json_arg(args.ppo_config, "--ppo-config")}
        cfg = TrainConfig(policy=args.policy, task=args.task, robots=tuple(robot_files(args.robots)),
                          seed=args.seed, preset=args.preset, policy_overrides=overrides,
                          task_overrides=_json_arg(args.task_config, "--task-config"),
                          ppo=from_dict(PPOConfig, ppo))
    train(cfg, out, resume=args.resume)
    print(f"run written to {out}")
    return 0


def eval_cmd(args) -> int:
    from hyperpolicy.rl.evaluate import evaluate_policy, load_run
    from hyperpolicy.utils.io import atomic_write_json

    run = load_run(args.run)
    robots = robot_files(args.robots)
    res = evaluate_policy(run, robots, episodes=args.episodes, deterministic=args.deterministic, task=args.task)
    width = max(len(n) for n in res["per_robot"])
    for name, r in res["per_robot"].items():
        print(f"{name:<{width}}  return {r['return']:9.1f} ± {r['return_std']:7.1f}   length {r['length']:6.0f}")
    print(f"{'mean':<{width}}  return {res['mean_return']:9.1f}             length {res['mean_length']:6.0f}")
    cost = inference_cost(run, robots[0], args.task)
    print(f"cost on {Path(robots[0]).stem}: actor {cost['actor_params']:,} params, {cost['step_flops']:,} FLOPs per "
          f"control step, {cost['generation_flops']:,} FLOPs per generation call (once per robot)")
    if args.json:
        atomic_write_json(args.json, {"run": str(args.run), "robots": str(args.robots), **res, "cost": cost})


def pack_cmd(args) -> int:
    from hyperpolicy.rl.evaluate import pack_run

    if Path(args.out).exists():
        raise CLIError(f"--out {args.out} already exists")
    out = pack_run(args.run, args.out, args.command)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"packed {args.run} into {out} ({size / 1e6:.2f} MB)")
    return 0


def inference_cost(run, robot: str, task: str | None = None) -> dict[str, int]:
    """Actor parameters and FLOPs (per control step, per generation call) on one robot, batch 1."""
    import torch

    from hyperpolicy.envs.locomotion import LocomotionEnv
    from hyperpolicy.nn.flops import policy_cost

    env = LocomotionEnv(robot, task or run.config.task, run.config.task_overrides, context_bounds=run.bounds)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    batch = {k: torch.from_numpy(v)[None] for k, v in run.normalize(obs).items()}
    return policy_cost(run.policy, batch)
    return 0
