"""The zoo table: per robot and task, its bundled decoder's recovery and the default search's result.

    python benchmarks/compare.py --tasks zoo --methods latent-default --seeds 0-2 --out benchmarks/results/zoo
    python benchmarks/zoo.py            # the markdown table of the finished runs (README, docs/zoo.md)
    MUJOCO_GL=egl python benchmarks/zoo.py --gifs docs/zoo   # one GIF per robot of a searched behaviour

Recovery is read from the decoder's card (measured on the shipped file by
``scripts/build_pretrained.py``); the search's figures from the records of ``compare.py`` in
``benchmarks/results/zoo`` (final return on 100 episodes, mean and standard deviation over seeds,
and the mean env steps a search used). With ``--sac``, the standard tasks' SB3 SAC runs in the same
folder are set beside the default search: their final return and env steps. With ``--gifs``, the
solution of seed 0 of each robot's task in :data:`GIFS` plays its first 300 steps (every second
frame, 240 x 180) into ``<robot>.gif``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import latent_envs

ROOT = Path(__file__).resolve().parents[1]
ZOO = ("swimmer", "walker2d", "ant", "inverteddoublependulum", "pusher")
RECORDS = ROOT / "benchmarks" / "results" / "zoo"
#: the searched behaviour each robot's GIF shows
GIFS = {"swimmer": "SwimmerForward-v0", "walker2d": "Walker2dForward-v0", "ant": "AntTurnLeft-v0",
        "inverteddoublependulum": "InvertedDoublePendulumStandard-v0", "pusher": "PusherReachLeft-v0"}


def _runs(task: str, method: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((RECORDS / task).glob(f"{method}-seed*.json"))]


def _result(runs: list[dict]) -> tuple[str, str]:
    if not runs:
        return "not run", "-"
    finals = [float(np.mean(r["final_returns"])) for r in runs]
    steps = np.mean([r["env_steps"] for r in runs])
    seeds = f"{len(runs)} seed{'s' * (len(runs) > 1)}"
    return f"{np.mean(finals):.1f} ± {np.std(finals):.1f} ({seeds})", f"{steps:,.0f}"


def table(sac: bool = False) -> str:
    head = "| robot | task | decoder | recovery | default search | env steps |"
    rule = "|---|---|---|---:|---|---:|"
    if sac:
        head, rule = head + " SAC | SAC env steps |", rule + "---|---:|"
    rows = [head, rule]
    for name in ZOO:
        family = latent_envs.load_family(name)
        card = json.loads((ROOT / "pretrained" / family.latent_decoder / "decoder.json").read_text())
        for i, task in enumerate(family.task_ids):
            recovery = card.get("recovery", {}).get("tasks", {}).get(task)
            cells = [family.title if i == 0 else "", f"`{task}`", f"`{family.latent_decoder}`" if i == 0 else "",
                     "-" if recovery is None else f"{recovery:.2f}", *_result(_runs(task, "latent-default"))]
            if sac:
                cells += list(_result(_runs(task, "sac"))) if task.endswith("Standard-v0") else ["", ""]
            rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def gif(task: str, path: Path, steps: int = 300, every: int = 2) -> None:
    """The first ``steps`` steps of the seed-0 default search's solution of ``task``, every ``every``-th frame."""
    import imageio.v3 as iio  # the render extra

    with np.load(RECORDS / task / "latent-default-seed0" / "solution.npz", allow_pickle=False) as f:
        params = f["params"]
    spec = latent_envs.find_task(task)
    policy = latent_envs.policy_family(spec.family, "medium").to_module(params)
    env = latent_envs.load_family(spec.family).make_env(spec.env_id, render_mode="rgb_array", width=240, height=180)
    obs, _ = env.reset(seed=0)
    frames = [env.render()]
    with torch.no_grad():
        for t in range(steps):
            obs, _, terminated, truncated, _ = env.step(policy(torch.as_tensor(obs)).numpy())
            if t % every == every - 1:
                frames.append(env.render())
            if terminated or truncated:
                break
    env.close()
    fps = env.metadata["render_fps"] / every
    iio.imwrite(path, np.stack(frames), extension=".gif", duration=1000 / fps, loop=0)
    print(f"{path}: {len(frames)} frames of {task}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sac", action="store_true", help="add the SAC runs of the standard tasks")
    parser.add_argument("--gifs", type=Path, help="write one GIF per robot into this folder instead")
    args = parser.parse_args()
    if args.gifs:
        args.gifs.mkdir(parents=True, exist_ok=True)
        for name, task in GIFS.items():
            gif(task, args.gifs / f"{name}.gif")
        return
    print(table(args.sac))


if __name__ == "__main__":
    main()
