"""The Point Maze's behaviour space at a glance: trajectories of decoded policies across the latent grid.

    python examples/maze_trajectories.py --side 8 --out maze.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np

from latent_envs import Decoder, load_decoder, load_family
from latent_envs.rollout.policies import play_episode

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after choosing the backend

FAMILY = "pointmaze"


def plot_trajectories(decoder: Decoder, path: str | Path, side: int = 8, seed: int = 0) -> Path:
    """Draw the maze with one episode of each decoded policy of a ``side x side`` grid over the
    decoder's latent box (its first two coordinates; the others at the box's centre), each
    trajectory coloured by its code (red: z1, blue: z2); write it to ``path`` (PNG).

    ``decoder``: a :class:`~latent_envs.Decoder` of the maze's family (``load_decoder`` gives one from a
    bundled name or a path). Episode ``i`` starts at ``reset(seed=seed + i)``.
    """
    if decoder.family.family != FAMILY:
        raise ValueError(f"decoder {decoder!r} is not of the {FAMILY} family")
    low, high = decoder.latent_box()
    axes = [np.linspace(low[d], high[d], side) for d in range(min(2, decoder.latent_dim))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
    codes = np.tile((low + high) / 2, (len(grid), 1))
    codes[:, : len(axes)] = grid
    unit = (grid - grid.min(axis=0)) / np.maximum(np.ptp(grid, axis=0), 1e-12)
    colours = np.column_stack([unit[:, 0], 0.35 * np.ones(len(unit)), unit[:, -1]])
    spec = load_family(FAMILY)
    env = spec.make_env(next(iter(spec.tasks)))  # no task terminates: every episode runs to the time limit
    fig, ax = plt.subplots(figsize=(5, 5))
    maze_map = env.unwrapped.maze.maze.maze_map
    rows, cols = len(maze_map), len(maze_map[0])
    for i, row in enumerate(maze_map):
        for j, cell in enumerate(row):
            if cell == 1:
                x, y = j - cols / 2, rows / 2 - i - 1
                ax.add_patch(plt.Rectangle((x, y), 1, 1, color="0.25"))
    for i, (params, colour) in enumerate(zip(decoder.decode(codes), colours, strict=True)):
        obs, _ = env.reset(seed=seed + i)
        points = [obs[:2]]
        net = decoder.family.to_module(params)
        play_episode(env, net.act, obs, lambda obs, *_, trail=points: trail.append(obs[:2]))
        xy = np.array(points)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1, alpha=0.8)
        ax.plot(*xy[-1], "o", color=colour, ms=3)
    env.close()
    ax.plot(*load_family(FAMILY).parameters["start"], "k*", ms=12, label="start")
    ax.set_xlim(-cols / 2, cols / 2)
    ax.set_ylim(-rows / 2, rows / 2)
    ax.set_aspect("equal")
    ax.set_title(f"{decoder!r}: {len(codes)} decoded policies\ncolour: z1 (red) x z2 (blue)", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def main(decoder: str = "pointmaze-medium-2d", side: int = 8, out: str = "pointmaze_trajectories.png") -> Path:
    """Draw one episode of each of ``side x side`` decoded policies in the maze; return the PNG's path."""
    return plot_trajectories(load_decoder(decoder), out, side=side)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decoder", default="pointmaze-medium-2d", help="a Point Maze decoder (name or path)")
    parser.add_argument("--side", type=int, default=8, help="codes per latent axis")
    parser.add_argument("--out", default="pointmaze_trajectories.png", help="the PNG to write")
    args = parser.parse_args()
    print(f"written: {main(args.decoder, args.side, args.out)}")
