"""The Point Maze's behaviour space at a glance: trajectories of decoded policies across the latent grid.

    python examples/maze_trajectories.py --side 8 --out maze.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

from latent_envs import load_decoder
from latent_envs.envs.point_maze import plot_trajectories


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
