"""Drive a Meta-World episode with an exported HyperVLA specialist: onnxruntime, numpy and Meta-World, no torch.

    # 1. the episode's first frame (no torch), rendered with the run's env settings (its config.json 'env')
    python examples/run_vla_specialist.py frame --task reach-v3 --seed 1000 --image-size 64 --camera corner \\
        --out first.png
    # 2. once, with torch: the hypernetwork reads the instruction and that frame and generates the specialist
    hyperpolicy vla export --run RUN --instruction "Reach the goal position." --image first.png --out reach.onnx
    # 3. the episode, with the specialist alone (onnxruntime; the camera and image size come from its metadata)
    python examples/run_vla_specialist.py run reach.onnx --task reach-v3 --seed 1000 --gif reach.gif

A specialist belongs to one episode: the hypernetwork generated it from that episode's first frame (object and
goal positions differ per seed), so ``run`` checks that the episode it resets starts from the exported frame, and
says so when it does not. Every step feeds the camera frame and the proprio to the graph and executes the first
action of the predicted chunk (``--action-mode chunk`` executes the metadata's ``n_action_steps`` instead), as
``hyperpolicy vla eval`` does. ``run`` prints the success, the episode length and that torch was never imported.
"""

from __future__ import annotations

import argparse
import sys
from collections import deque

import numpy as np

from hyperpolicy.envs.manipulation.metaworld_env import MetaWorldConfig, MetaWorldEnv  # no torch
from hyperpolicy.runtime import SpecialistError, VLASpecialist  # onnxruntime + numpy


class UsageError(Exception):
    """A mistake in the command line: printed as one line, exit code 2."""


def make_env(task: str, seed: int, camera: str, image_size: int, max_steps: int) -> MetaWorldEnv:
    try:
        cfg = MetaWorldConfig(task=task, seed=seed, camera=camera, image_size=image_size, max_episode_steps=max_steps)
    except ValueError as e:  # unknown task, camera or size: the config names the field
        raise UsageError(str(e)) from e
    return MetaWorldEnv(cfg)


def frame_cmd(args) -> int:
    from PIL import Image

    with make_env(args.task, args.seed, args.camera, args.image_size, 500) as env:
        obs, _ = env.reset(seed=args.seed)
        Image.fromarray(obs[env.image_key]).save(args.out)
    print(f"first frame of {args.task} (seed {args.seed}, {args.camera} camera, {args.image_size} px) -> {args.out}")
    return 0


def run_cmd(args) -> int:
    pi = VLASpecialist.load(args.specialist)
    meta = pi.meta
    if meta["obs"] != "image":
        raise UsageError(f"{args.specialist}: reads the environment state (obs 'state'); this example drives image "
                         f"specialists")
    limit = args.max_steps or int(meta.get("max_episode_steps") or 500)
    frames = []
    with make_env(args.task, args.seed, meta["camera"], int(meta["image_size"]), limit) as env:
        obs, _ = env.reset(seed=args.seed)
        if not pi.matches_first_frame(obs[env.image_key]):
            print(f"note: this episode ({args.task}, seed {args.seed}) does not start from the frame the specialist "
                  f"was generated from; it acts anyway")
        queue: deque[np.ndarray] = deque()
        success, length = False, 0
        while True:
            if args.gif:
                frames.append(obs[env.image_key])
            if args.action_mode == "first":
                action = pi(obs[env.image_key], obs["observation.state"])[0]
            else:
                if not queue:
                    queue.extend(pi(obs[env.image_key], obs["observation.state"])[: int(meta["n_action_steps"])])
                action = queue.popleft()
            obs, _, terminated, truncated, info = env.step(np.asarray(action, np.float32))
            length += 1
            if info["success"]:
                success = True
                break
            if terminated or truncated:
                break
    if args.gif:
        import imageio.v2 as imageio

        imageio.mimsave(args.gif, frames, duration=1 / 20, loop=0)
    print(f"{args.task} seed {args.seed}: {'success' if success else 'no success'} after {length} steps "
          f"('{pi.instruction}'; torch imported: {'torch' in sys.modules})")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("frame", help="render an episode's first frame to a PNG (the input of vla export)")
    f.add_argument("--task", required=True, help="Meta-World v3 task, e.g. reach-v3")
    f.add_argument("--seed", type=int, default=1000, help="MT1 layout seed and reset seed (default %(default)s)")
    f.add_argument("--camera", default="corner")
    f.add_argument("--image-size", type=int, default=64)
    f.add_argument("--out", required=True, help="PNG file")
    f.set_defaults(func=frame_cmd)
    r = sub.add_parser("run", help="drive one episode with an exported specialist (onnxruntime only)")
    r.add_argument("specialist", help="ONNX file written by `hyperpolicy vla export`")
    r.add_argument("--task", required=True, help="Meta-World v3 task of the episode")
    r.add_argument("--seed", type=int, default=1000, help="the seed the first frame was rendered with")
    r.add_argument("--action-mode", choices=["first", "chunk"], default="first")
    r.add_argument("--max-steps", type=int, default=None, help="episode limit (default: the run's)")
    r.add_argument("--gif", default=None, help="also write the episode as a GIF")
    r.set_defaults(func=run_cmd)
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, SpecialistError) as e:
        print(f"run_vla_specialist.py: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
