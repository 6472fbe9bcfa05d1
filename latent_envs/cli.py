"""The ``latent-envs`` command line."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._checks import MAX_SEED, check_integer
from .envs.catalogue import FAMILY_NAMES
from .envs.gym_family import import_gym_packages
from .envs.registration import register_task_file

if TYPE_CHECKING:
    import torch

    from .latent.decoder import Decoder
    from .pretraining.dataset import PolicyDataset


def _check_counts(args: argparse.Namespace, **lows: int) -> None:
    """A ValueError naming the first option of ``args`` below its lowest value in ``lows``."""
    for name, low in lows.items():
        value = getattr(args, name)
        if value is not None and value < low:
            raise ValueError(f"--{name.replace('_', '-')} must be at least {low}, got {value}")


def _random(args: argparse.Namespace) -> int:
    from . import evaluate, list_tasks, policy_family
    from .device import resolve_device
    from .pretraining.dataset import MAX_POLICIES

    _check_counts(args, n=1, episodes=1, seed=0)
    check_integer("--n", args.n, 1, MAX_POLICIES + 1)
    check_integer("--seed", args.seed, 0, MAX_SEED)
    device = resolve_device(args.device)
    family = policy_family(args.family, args.size)
    tasks = list_tasks(args.family) if args.task is None else args.task
    print(f"{args.n} random {args.size} policies ({family.num_params} parameters, U[-1, 1)) "
          f"of seed {args.seed} on {args.family}, {args.episodes} episode(s) each")
    start = time.perf_counter()
    if args.ray or args.address:
        from .distributed import PolicyRecipe, evaluate_sharded

        if device.type != "cpu":
            raise ValueError("--ray evaluates on the Ray workers' CPUs: leave out --device")
        result = evaluate_sharded(tasks, PolicyRecipe(args.family, args.size, args.seed, range(args.n)),
                                  episodes=args.episodes, seed=args.seed, address=args.address,
                                  progress=not args.quiet)
    else:
        policies = family.init(args.seed, range(args.n))
        result = evaluate(tasks, policies, policy=family, episodes=args.episodes, seed=args.seed,
                          progress=not args.quiet, device=device)
    elapsed = time.perf_counter() - start
    print(result.summary())
    # an episode runs until every task has ended: its simulated length is the longest of them
    steps = int(np.maximum.reduce([result.lengths[t] for t in result.tasks]).sum())
    print(f"{steps:,} env-steps simulated in {elapsed:.2f} s ({steps / elapsed:,.0f} env-steps/s)")
    return 0


def _pretrain(args: argparse.Namespace) -> int:
    from .device import resolve_device
    from .pretraining.pretrain import finished_run, pretrain

    device = resolve_device(args.device)
    if args.family is None and args.env is None:
        raise ValueError(f"pretrain needs --family ({', '.join(FAMILY_NAMES)}) or --env (a Gymnasium id)")
    if args.family is not None and args.env is not None:
        raise ValueError("pretrain takes --family or --env, not both")
    start = time.perf_counter()
    done = finished_run(args.out, args.epochs) if Path(args.out).is_dir() else None
    decoder = pretrain(args.family, args.size, args.n, args.latent_dim, args.seed, args.out,
                       keep=args.keep, k=args.knn, progress=not args.quiet, env=args.env, epochs=args.epochs,
                       lr=args.lr, device=device)
    losses = decoder.card["losses"]
    if done is not None:
        print(f"{args.out} holds a finished run ({done} epochs) of {decoder!r}: left untouched "
              "(pass a larger --epochs to train on)")
    else:
        print(f"{decoder!r} saved to {args.out} in {time.perf_counter() - start:.1f} s "
              f"(final train loss {losses['train']:.4f}, hold-out {losses['holdout']:.4f})")
    print(f"evaluate it with: latent-envs evaluate {args.out}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from ._io import run_lock, writable_folder
    from .device import resolve_device
    from .latent.decoder import load_decoder
    from .pretraining.latent_space import evaluate_latent, plot_landscapes

    device = resolve_device(args.device)
    decoder = load_decoder(args.decoder)
    folder, out = _evaluation_folders(args)
    data_path = Path(args.dataset) if args.dataset else _recipe_path(folder) if folder else out / "dataset.npz"
    if not data_path.exists() and (args.dataset or folder is not None):
        raise ValueError(f"no dataset recipe at {data_path}: pass --dataset (recovery needs the dataset's returns)")
    plots = Path(args.plots) if args.plots else out / "plots"
    with run_lock(out):
        writable_folder(plots, "the --plots folder")
        dataset = _evaluation_dataset(decoder, data_path, progress=not args.quiet, device=device)
        result = evaluate_latent(decoder, dataset, box=args.box, seed=args.seed, progress=not args.quiet,
                                 device=device)
        print(f"{decoder!r}, latent box {args.box}, {len(result.codes)} decoded policies")
        print(result.table())
        decoder.card["recovery"] = result.record(decoder)
        if out == folder:
            decoder.save_card(out)
        else:  # a copy of the decoder beside its evaluation; the source stays as it is
            decoder.save(out, dtype=decoder.storage)
        print(f"recovery recorded in {out / 'decoder.json'}")
        paths = plot_landscapes(result, plots, title=f"{decoder.latent_dim}D")
    print(f"landscape plots: {paths[0].parent}/")
    return 0


def _evaluation_folders(args: argparse.Namespace) -> tuple[Path | None, Path]:
    """``(the decoder's run folder, or None for a bundled decoder; the folder of the evaluation)``:
    ``--out``, else the run folder, else ``runs/evaluate/<name>`` (the package stays read-only)."""
    from .latent.decoder import is_bundled

    source = Path(args.decoder)
    named = is_bundled(args.decoder)  # a bundled name, even beside a folder of the same name
    folder = (source if source.is_dir() else source.parent) if source.exists() and not named else None
    if folder is not None and not _in_package(folder):
        return folder, Path(args.out) if args.out else folder
    return None, Path(args.out) if args.out else Path("runs/evaluate") / (folder.name if folder else args.decoder)


def _recipe_path(folder: Path) -> Path:
    """``folder/dataset.npz``; for ``pretrain``'s best hold-out decoder, ``RUN/best``, its run's ``RUN/dataset.npz``."""
    path = folder / "dataset.npz"
    if not path.exists() and folder.name == "best" and (folder.parent / "dataset.npz").exists():
        return folder.parent / "dataset.npz"
    return path


def _evaluation_dataset(decoder: Decoder, path: Path, progress: bool, device: torch.device) -> PolicyDataset:
    """The dataset recipe at ``path``; if there is none (a bundled decoder), the dataset of the
    decoder card's recipe, generated and saved there."""
    from .pretraining.dataset import PolicyDataset, generate_dataset

    if path.exists():
        return PolicyDataset.load(path)
    recipe = decoder.card["dataset"]
    dataset = generate_dataset(decoder.card["family"], decoder.card["size"], recipe["n"], recipe["seed"],
                               keep=recipe["keep"], k=recipe["k"], progress=progress, device=device)
    dataset.save(path)
    return dataset


def _in_package(folder: Path) -> bool:
    from importlib import resources

    from .latent.decoder import BUNDLE

    with resources.as_file(resources.files(BUNDLE)) as root:
        return folder.resolve().is_relative_to(Path(root).resolve())


def _optimize(args: argparse.Namespace) -> int:
    from .optim.optimize import float32_values, optimize

    result = optimize(
        args.env_id,
        args.decoder,
        args.algo,
        args.generations,
        args.seed,
        args.out,
        final_episodes=args.final_episodes,
        progress=not args.quiet,
        overwrite=args.overwrite,
        video=args.video,
        device=args.device,
        warm_start=args.warm_start,
        settings=args.settings,
        budget=args.budget,
        until_solved=args.until_solved,
        refine=args.refine,
    )
    stopped = {"budget": " (the budget's end)", "solved": " (solved)"}.get(result.stopped, "")
    print(f"{result.algo} on {result.env_id} with decoder {result.decoder}: {result.env_steps:,} env steps used"
          f"{stopped}")
    print(
        f"solution: latent code {float32_values(result.latent_code)}; return over "
        f"{len(result.final_returns)} episodes {result.final_return:.2f} +- {result.final_returns.std():.2f}"
    )
    print(f"learning curve, solution and summary in {result.out}/")
    if args.video:
        print(f"the solution's episode: {args.video}")
    return 0


def _grid(args: argparse.Namespace) -> int:
    from .distributed import grid, parse_seeds, run_grid

    _check_counts(args, generations=1, final_episodes=1, num_cpus=1, warm_start=0)
    runs = grid(args.tasks, args.algorithms, parse_seeds(args.seeds), decoder=args.decoder,
                generations=args.generations, final_episodes=args.final_episodes, warm_start=args.warm_start,
                settings=args.settings, budget=args.budget, until_solved=args.until_solved, refine=args.refine)
    outcomes = run_grid(runs, args.out, address=args.address, num_cpus=args.num_cpus, overwrite=args.overwrite,
                        progress=not args.quiet, gym_packages=args.gym_packages)
    print(f"{'run':<48}{'status':>10}{'final return':>14}")
    for o in outcomes:
        score = f"{o.summary['final_return_mean']:.2f}" if o.summary else "-"
        print(f"{o.folder.name:<48}{o.status:>10}{score:>14}" + (f"  {o.error}" if o.error else ""))
    failed = sum(o.status == "failed" for o in outcomes)
    print(f"{len(outcomes)} runs in {args.out}/: {sum(o.status == 'skipped' for o in outcomes)} finished before, "
          f"{sum(o.status == 'finished' for o in outcomes)} now, {failed} failed")
    return 1 if failed else 0


def _tasks(args: argparse.Namespace) -> int:
    from .envs.catalogue import all_tasks

    print(f"{'task id':<36} {'latent twin (action: a latent code)':<44} description")
    for task in all_tasks().values():
        print(f"{task.env_id:<36} {task.latent_env_id:<44} {task.description}")
    return 0


def _family_options(parser: argparse.ArgumentParser, any_env: bool) -> None:
    """``--family`` and ``--size``; with ``any_env``, ``--env``, a Gymnasium id (the command
    checks that one of ``--family`` and ``--env`` is given)."""
    parser.add_argument("--family", choices=FAMILY_NAMES, default=None if any_env else "mountaincar",
                        help="catalogue family" + (" (or --env)" if any_env else " (default mountaincar)"))
    if any_env:
        parser.add_argument("--env", help="any Gymnasium id with a Box action space instead of a family, "
                            "e.g. Pendulum-v1 (its own reward is the task)")
    parser.add_argument("--size", default="medium", help="policy size: small, medium or large (default medium)")


def _device_option(parser: argparse.ArgumentParser, what: str) -> None:
    """``--device``: where ``what``."""
    parser.add_argument("--device", default="cpu", help=f"where {what}, the physics staying on the CPU: cpu "
                        "(default), cuda, cuda:N or auto (CUDA if present)")


def _settings_options(parser: argparse.ArgumentParser, algo: bool = True) -> None:
    """``--settings`` and the options that change them: ``--algo`` (with ``algo``), ``--generations``,
    ``--warm-start``, ``--budget``, ``--until-solved`` and ``--refine``."""
    from .optim.settings import ALGOS, REFINE, SETTINGS

    parser.add_argument("--settings", choices=SETTINGS, default="default",
                        help="the task's default search (a warm start, then CMA-ES) or the paper's Latent PGPE")
    if algo:
        parser.add_argument("--algo", choices=ALGOS, help="search algorithm (default: the settings')")
    parser.add_argument("--generations", type=int, help="generations (default: the settings')")
    parser.add_argument("--warm-start", type=int, metavar="N",
                        help="score N uniform codes first and start pgpe/cma at the best (counted in the env "
                        "steps; default: the settings'; 0: start at the box's centre)")
    parser.add_argument("--budget", type=int, metavar="ENV_STEPS",
                        help="the most env steps the search may use (warm start, generations, restarts, "
                        "selection, refinement); it stops with the solution it holds (default: the settings' "
                        "generations)")
    parser.add_argument("--until-solved", action="store_true",
                        help="stop once the solution's evaluation reaches the task's reward_threshold")
    parser.add_argument("--refine", choices=(*REFINE, "none"),
                        help="then go on in the decoded policy's weights: Parameter PGPE from the latent "
                        "solution (weights) or SAC with the decoded policy as its actor (sac); default: the settings'")


def build_parser() -> argparse.ArgumentParser:
    from ._version import __version__
    from .optim.optimize import ALGOS, QUICK_TRIAL
    from .pretraining.autoencoder import TrainConfig

    parser = argparse.ArgumentParser(
        prog="latent-envs",
        description="Behavioural Gymnasium tasks and a batched policy-evaluation engine.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--gym-packages", nargs="+", default=[], metavar="MODULE",
                        help="import these modules first: the user's own env modules, which register their envs "
                        "with Gymnasium (Gymnasium-Robotics' envs need none)")
    common.add_argument("--task-file", nargs="+", default=[], metavar="FILE",
                        help="JSON files of tasks of your own, registered first: {\"tasks\": {\"NS/Name-vN\": "
                        "{\"family\": ..., \"reward\": {...}, \"terminates_when\": ...}}} (see the README)")
    sub = parser.add_subparsers(dest="command", required=True)

    random = sub.add_parser(
        "random",
        parents=[common],
        help="evaluate a batch of random MLP policies on a family's tasks and print a table",
        description="Draw N random policies (every parameter U[-1, 1), seeded) and evaluate "
        "them for full episodes on every task of an environment family with the batched engine.",
    )
    _family_options(random, any_env=False)
    random.add_argument("--n", type=int, default=10_000, help="number of policies (default 10000)")
    random.add_argument("--episodes", type=int, default=1, help="episodes per policy")
    random.add_argument("--seed", type=int, default=0, help="seed of the policies and the episodes (default 0)")
    random.add_argument("--task", nargs="+", help="task ids (default: every task of the family)")
    _device_option(random, "the policy forward runs")
    random.add_argument("--quiet", action="store_true", help="no progress bar")
    random.add_argument("--ray", action="store_true", help="shard the policies over Ray workers (a local Ray, "
                        "or --address's cluster; the ray extra)")
    random.add_argument("--address", help="the Ray cluster of --ray (e.g. auto, or HOST:PORT)")
    random.set_defaults(run=_random)

    pre = sub.add_parser(
        "pretrain",
        parents=[common],
        help="generate a novelty-filtered policy dataset and train a behavioural autoencoder",
        description="Generate N random policies, keep the most novel (kNN distance of their actions "
        "on the family's probe states), and train the behavioural autoencoder; writes the dataset "
        "recipe, per-epoch checkpoints and the decoder into --out, and resumes a partial run there. "
        "With --env, any Gymnasium env is profiled first (standardisation, probe states).",
    )
    _family_options(pre, any_env=True)
    pre.add_argument("--n", type=int, default=10_000, help="policies generated before filtering (default %(default)s)")
    pre.add_argument("--latent-dim", type=int, default=2, help="latent dimension k (default %(default)s)")
    pre.add_argument("--seed", type=int, default=0, help="seed of the dataset and the training (default 0)")
    pre.add_argument("--keep", type=float, default=0.9,
                     help="fraction of the most novel policies kept (default %(default)s)")
    pre.add_argument("--knn", type=int, default=15, help="neighbours of the novelty score (default %(default)s)")
    pre.add_argument("--epochs", type=int, default=TrainConfig.epochs, help="training epochs (default 50, the paper's)")
    pre.add_argument(
        "--lr",
        type=float,
        default=None,
        help="Adam learning rate (default: the family's, 1e-4 as the paper for mountaincar, reacher and any "
        "--env, 1e-3 for the other catalogue families)",
    )
    pre.add_argument("--out", required=True, help="output folder, locked while the run writes into it (a partial run "
                     "there is resumed, a finished one left untouched, or trained on to a larger --epochs)")
    _device_option(pre, "the dataset's policy forward and the training run")
    pre.add_argument("--quiet", action="store_true", help="no progress bars")
    pre.set_defaults(run=_pretrain)

    ev = sub.add_parser(
        "evaluate",
        parents=[common],
        help="performance recovery and landscape plots of a trained decoder",
        description="Decode a grid over the decoder's latent box, evaluate the decoded policies and "
        "the dataset's on every task of the family, print the performance recovery per task and "
        "write one landscape PNG per task.",
    )
    ev.add_argument("decoder", help="a pretrain output folder, a decoder.json/decoder.safetensors path, or a bundled "
                    "decoder name (e.g. mountaincar-medium-2d)")
    ev.add_argument("--dataset", help="dataset recipe (default: dataset.npz beside the decoder; a bundled decoder's "
                    "is generated again from its card into --out)")
    ev.add_argument("--out", help="folder of the evaluation: the card with the recovery (and a copy of the decoder "
                    "if it is not the decoder's folder) and plots/ (default: the decoder's folder; a bundled "
                    "decoder: runs/evaluate/<name>)")
    ev.add_argument(
        "--box",
        choices=("minmax", "tukey", "iqr"),
        default="minmax",
        help="latent box reading: range, Tukey fences or [Q1, Q3] of the training codes",
    )
    ev.add_argument("--seed", type=int, default=0, help="episode seed")
    ev.add_argument("--plots", help="folder for the PNGs (default: plots/ in --out)")
    _device_option(ev, "the decoding and the policy forward run")
    ev.add_argument("--quiet", action="store_true", help="no progress bars")
    ev.set_defaults(run=_evaluate)

    opt = sub.add_parser(
        "optimize",
        parents=[common],
        help="latent behaviour optimization of a task (no arguments: the quick Mountain Car trial)",
        description="Search the latent codes of a latent task with PGPE, CMA-ES, PPO or SAC; evaluate "
        "the solution on fresh episodes; write the learning curve (CSV + PNG), the solution (latent "
        "code + decoded policy weights) and a summary. The default search is the task's (a warm start "
        "from a batch of codes, then CMA-ES); --settings paper is the paper's Latent PGPE. Without "
        f"arguments: {QUICK_TRIAL} with the bundled Mountain Car Medium 2D decoder.",
    )
    opt.add_argument("env_id", nargs="?", default=QUICK_TRIAL,
                     help=f"latent task id (default {QUICK_TRIAL}), or the Gymnasium id of a --decoder made by "
                     "pretrain --env")
    opt.add_argument("--decoder", help="bundled decoder name or path (default: the task's bundled decoder)")
    _settings_options(opt)
    opt.add_argument("--seed", type=int, default=0, help="seed of the search and its episodes")
    opt.add_argument("--final-episodes", type=int, default=100, help="episodes of the final evaluation")
    opt.add_argument("--out", help="output folder (default runs/optimize/<task>-<algo>-seed<seed>); refused if it "
                     "holds another run, unless --overwrite")
    opt.add_argument("--overwrite", action="store_true", help="replace another run's outputs in --out")
    opt.add_argument("--video", help="write the solution's episode to this .gif (or .mp4, with imageio-ffmpeg)")
    _device_option(opt, "the decoding, the policy forward and SB3's networks run")
    opt.add_argument("--quiet", action="store_true", help="no progress bar")
    opt.set_defaults(run=_optimize)

    grd = sub.add_parser(
        "grid",
        parents=[common],
        help="optimize runs of tasks x algorithms x seeds on Ray, resumable",
        description="Run latent-envs optimize for every task, algorithm and seed, one Ray task each (a local "
        "Ray, or --address's cluster; the ray extra), each into its own folder <Task>-<search>-seed<seed> of "
        "--out (<Task>-<decoder>-<search>-seed<seed> with --decoder). Run again, it skips the finished runs and "
        "starts the unfinished ones afresh.",
    )
    grd.add_argument("--tasks", nargs="+", required=True, help="latent task ids (plain task ids mean their twins), "
                     "or Gymnasium ids of a --decoder made by pretrain --env")
    grd.add_argument("--algorithms", nargs="+", choices=ALGOS, help="search algorithms (default: the settings')")
    grd.add_argument("--seeds", nargs="+", default=["0"], help="seeds and ranges, e.g. 0-9 12 (default 0)")
    grd.add_argument("--decoder", help="bundled decoder name or path (default: each task's bundled decoder)")
    grd.add_argument("--final-episodes", type=int, default=100, help="episodes of each final evaluation")
    _settings_options(grd, algo=False)
    grd.add_argument("--out", required=True, help="the grid's folder, one subfolder per run")
    grd.add_argument("--overwrite", action="store_true", help="replace folders that hold other runs")
    grd.add_argument("--address", help="an existing Ray cluster (e.g. auto, or HOST:PORT); default a local Ray")
    grd.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default all)")
    grd.add_argument("--quiet", action="store_true", help="no progress bar")
    grd.set_defaults(run=_grid)

    tasks = sub.add_parser("tasks", parents=[common], help="list the registered task ids and their latent twins")
    tasks.set_defaults(run=_tasks)
    return parser


#: set by SIGTERM, which then stops the command as Ctrl-C does (Ray turns any other exception a
#: signal handler raises while it waits into a KeyboardInterrupt of its own, or drops it)
_TERMINATED = threading.Event()


def _terminate(signum: int, frame: object) -> None:
    _TERMINATED.set()
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = signal.getsignal(signal.SIGTERM)
    if handler is signal.SIG_DFL and threading.current_thread() is threading.main_thread():
        _TERMINATED.clear()  # SIGTERM ends the command as Ctrl-C does: locks released, a local Ray shut down
        signal.signal(signal.SIGTERM, _terminate)
    try:
        import_gym_packages(args.gym_packages)
        for path in args.task_file:
            register_task_file(path)
        return args.run(args)
    except BrokenPipeError:  # the reader of stdout stopped early (e.g. | head): end quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (ValueError, OSError) as error:
        print(f"latent-envs: error: {error}", file=sys.stderr)
        return 2
    except MemoryError:
        print("latent-envs: error: out of memory: ask for fewer policies, episodes or a smaller model",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if _TERMINATED.is_set():
            print("latent-envs: terminated", file=sys.stderr)
            return 128 + signal.SIGTERM
        print("latent-envs: interrupted", file=sys.stderr)
        return 130
    finally:
        if signal.getsignal(signal.SIGTERM) is _terminate:
            signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
