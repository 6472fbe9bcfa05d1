"""Sharded evaluation on a local Ray against the in-process engine, on the same policies.

Evaluates ``--n`` random policies (seed 0) of a family on all its tasks, one episode each: in
this process with the engine on 1 and on ``--cpus`` threads (timed with the policies'
generation, which Ray's workers also do), and with :func:`latent_envs.distributed.evaluate_sharded`
over 1 and ``--cpus`` workers of a local Ray of ``--cpus`` CPUs (the policies travel as seed +
indices). Prints the seconds of each and each Ray time over the engine's on as many CPUs, and
asserts that all the returns and lengths are bit-identical. Ray's start and its workers' first
import of latent-envs are timed apart, once.

    python benchmarks/ray_evaluate.py [--n 20000] [--family mountaincar] [--size medium] [--cpus 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import latent_envs
from latent_envs.distributed import PolicyRecipe, connect, evaluate_sharded


def timed(call):
    start = time.perf_counter()
    result = call()
    return result, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20_000, help="policies")
    parser.add_argument("--family", default="mountaincar", choices=latent_envs.FAMILY_NAMES)
    parser.add_argument("--size", default="medium", help="policy size")
    parser.add_argument("--cpus", type=int, default=2, help="the engine's threads and the local Ray's CPUs")
    args = parser.parse_args()
    tasks = latent_envs.list_tasks(args.family)
    recipe = PolicyRecipe(args.family, args.size, 0, range(args.n))

    _, start = timed(lambda: connect(num_cpus=args.cpus))
    _, warm = timed(lambda: evaluate_sharded(tasks, PolicyRecipe(args.family, args.size, 0, range(4)),
                                             shards=args.cpus, progress=False))
    print(f"Ray: start {start:.1f} s, first tasks (workers import latent-envs) {warm:.1f} s")
    engine, results = {}, []
    for cpus in dict.fromkeys((1, args.cpus)):
        result, engine[cpus] = timed(lambda c=cpus: latent_envs.evaluate(tasks, recipe.params(), threads=c,
                                                                         progress=False))
        results.append(result)
    ray = {}
    for cpus in engine:
        result, ray[cpus] = timed(lambda c=cpus: evaluate_sharded(tasks, recipe, shards=c, progress=False))
        results.append(result)
    for result in results[1:]:
        for task in tasks:
            assert np.array_equal(result.returns[task], results[0].returns[task]), task
            assert np.array_equal(result.lengths[task], results[0].lengths[task]), task
    print(f"{args.n:,} {args.size} {args.family} policies, {len(tasks)} tasks, 1 episode each; "
          "all returns and lengths bit-identical")
    print(f"{'CPUs':>4}{'engine (s)':>12}{'Ray (s)':>10}{'Ray / engine':>14}")
    for cpus in engine:
        print(f"{cpus:>4}{engine[cpus]:>12.2f}{ray[cpus]:>10.2f}{ray[cpus] / engine[cpus]:>13.2f}x")


if __name__ == "__main__":
    main()
