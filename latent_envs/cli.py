"""The ``latent-envs`` command line."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

from .catalogue import FAMILY_NAMES, load_family


def _random(args: argparse.Namespace) -> int:
    from . import evaluate, list_tasks, policy_family

    family = policy_family(args.env, args.policy)
    tasks = list_tasks(args.env) if args.task is None else args.task
    print(f"{args.n} random {args.policy} policies ({family.num_params} parameters, U[-1, 1)) "
          f"of seed {args.seed} on {args.env}, {args.episodes} episode(s) each")
    policies = family.init(args.seed, range(args.n))
    start = time.perf_counter()
    result = evaluate(tasks, policies, policy=family, episodes=args.episodes, seed=args.seed,
                      progress=not args.quiet)
    elapsed = time.perf_counter() - start
    print(result.summary())
    steps = sum(int(result.lengths[t].sum()) for t in {load_family(args.env).tasks[t].terminates_when: t
                                                       for t in result.tasks}.values())
    print(f"{steps:,} env-steps in {elapsed:.2f} s ({steps / elapsed:,.0f} env-steps/s)")
    return 0


def _tasks(args: argparse.Namespace) -> int:
    for name in FAMILY_NAMES:
        spec = load_family(name)
        for task in spec.tasks.values():
            print(f"{task.env_id:<40} {task.description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="latent-envs",
        description="Behavioural Gymnasium tasks and a batched policy-evaluation engine.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    random = sub.add_parser(
        "random",
        help="evaluate a batch of random MLP policies on a family's tasks and print a table",
        description="Draw N random policies (every parameter U[-1, 1), seeded) and evaluate "
        "them for full episodes on every task of an environment family with the batched engine.",
    )
    random.add_argument("--env", choices=FAMILY_NAMES, default="mountaincar", help="environment family")
    random.add_argument("--policy", default="medium", help="policy size: small, medium or large")
    random.add_argument("--n", type=int, default=10_000, help="number of policies (default 10000)")
    random.add_argument("--episodes", type=int, default=1, help="episodes per policy")
    random.add_argument("--seed", type=int, default=0, help="seed of the policies and the episodes")
    random.add_argument("--task", nargs="+", help="task ids (default: every task of the family)")
    random.add_argument("--quiet", action="store_true", help="no progress bar")
    random.set_defaults(run=_random)

    tasks = sub.add_parser("tasks", help="list the registered task ids")
    tasks.set_defaults(run=_tasks)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ValueError as error:
        print(f"latent-envs: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
