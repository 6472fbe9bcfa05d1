"""Train, export and measure the decoders bundled in ``pretrained/``.

    python scripts/build_pretrained.py                  # every bundled decoder, in order
    python scripts/build_pretrained.py hopper-medium-8d # only some

Each decoder is made by the package's own pipeline (:func:`latent_envs.pretrain`, the same as
``latent-envs pretrain``) in ``runs/pretrained/<name>/``, which keeps the dataset recipe and the
per-epoch checkpoint: an interrupted build resumes where it stopped. The last-epoch decoder is
then exported to ``pretrained/<name>/`` (float16 storage for the Large family), re-loaded from
there, and its performance recovery per task measured *on the exported file* and written into its
card (``decoder.json``) and a short ``README.md``. Decoders of one family, size and dataset share
the dataset recipe and the dataset's returns (cached in ``runs/pretrained/``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from latent_envs import Decoder, PolicyDataset, load_family, pretrain  # noqa: E402
from latent_envs._io import atomic_write  # noqa: E402
from latent_envs.pretraining.autoencoder import TrainConfig  # noqa: E402
from latent_envs.pretraining.latent_space import dataset_returns, evaluate_latent  # noqa: E402

RUNS = ROOT / "runs" / "pretrained"
OUT = ROOT / "pretrained"


@dataclass(frozen=True)
class Spec:
    family: str
    size: str
    latent_dim: int
    n: int = 10_000
    seed: int = 0
    float16: bool = False
    lr: float | None = None  #: None: the family's catalogue rate

    @property
    def name(self) -> str:
        return f"{self.family}-{self.size}-{self.latent_dim}d"

    @property
    def command(self) -> str:
        lr = "" if self.lr is None else f" --lr {self.lr:g}"
        return (f"latent-envs pretrain --family {self.family} --size {self.size} --n {self.n} "
                f"--latent-dim {self.latent_dim} --seed {self.seed}{lr} --out runs/pretrained/{self.name}")


# In build order: the quick Mountain Car ones, then the decoders the latent tasks use by default,
# then the rest; the Large one (50 epochs of 1.3-2.5 minutes on 2 cores); the robots of the zoo last. Reacher
# uses 10k policies, not the paper's 100k (CPU budget: 50 epochs over 100k Reacher policies take hours on 2 cores).
# Every decoder trains at its family's catalogue rate (tasks/*.json "autoencoder_lr"): the paper's 1e-4 for
# Mountain Car and Reacher; 1e-3 for Hopper and HalfCheetah, whose decoders collapse towards policies that act
# alike in every state at 1e-4 (benchmarks/learning_rate.py, docs/pretraining.md). Those were built with an explicit
# --lr 1e-3, recorded in their READMEs.
SPECS = (
    [Spec("mountaincar", "medium", k) for k in (1, 2, 3)]
    + [Spec("mountaincar", "small", 3)]
    + [Spec("reacher", "medium", 5), Spec("halfcheetah", "medium", 8, lr=1e-3), Spec("hopper", "medium", 8, lr=1e-3)]
    + [Spec("reacher", "medium", k) for k in (2, 3, 8)]
    + [Spec("halfcheetah", "medium", k, lr=1e-3) for k in (5, 16)]
    + [Spec("hopper", "medium", k, lr=1e-3) for k in (5, 16)]
    + [Spec("pointmaze", "medium", 2)]
    + [Spec("mountaincar", "large", 2, float16=True)]
    + [Spec("inverteddoublependulum", "medium", 3), Spec("pusher", "medium", 5), Spec("walker2d", "medium", 8),
       Spec("ant", "medium", 8), Spec("swimmer", "medium", 5)]
)


def _dataset_scores(spec: Spec, dataset: PolicyDataset) -> dict[str, np.ndarray]:
    return dataset_returns(
        dataset, seed=0, cache=RUNS / f"returns-{spec.family}-{spec.size}-n{spec.n}-seed{spec.seed}.npz"
    )


def _markdown(spec: Spec, card: dict) -> str:
    rec = card["recovery"]
    rows = "\n".join(
        f"| `{task}` | {lb:.2f} | {ub:.2f} | {ubl:.2f} | {r:.2f} |" for task, (lb, ub, ubl, r) in rec["bounds"].items()
    )
    return f"""# {spec.name}

A {card["latent_dim"]}-dimensional latent space of {spec.family} {spec.size} policies
({card["num_params"]:,} parameters), bundled with latent-envs.

```python
decoder = latent_envs.load_decoder("{spec.name}")
```

- Made with: `{spec.command}` (last epoch of {card["training"]["epochs"]}; final train loss
  {card["losses"]["train"]:.4g}, hold-out {card["losses"]["holdout"]:.4g}).
- Dataset: {card["dataset"]["n"]:,} random policies (seed {card["dataset"]["seed"]}), the
  {card["dataset"]["kept"]:,} most novel kept ({card["dataset"]["k"]}-NN novelty).
- Stored as {card["storage"]}; latent box (`{card["latent_box"]}` of the training codes):
  low {np.round(rec["box_low"], 3).tolist()}, high {np.round(rec["box_high"], 3).tolist()}.

## Performance recovery (measured on this file)

{rec["codes"]:,} decoded policies ({rec["grid"]}) and the dataset's policies, one episode each
(episode seed {rec["episode_seed"]}); recovery = (ub_L - lb_D) / (ub_D - lb_D).

| task | lb_D | ub_D | ub_L | recovery |
|---|---:|---:|---:|---:|
{rows}
"""


def build(spec: Spec, force: bool = False) -> None:
    target = OUT / spec.name
    card_path = target / "decoder.json"
    if not force and card_path.exists() and "recovery" in json.loads(card_path.read_text()):
        print(f"{spec.name}: done")
        return
    run = RUNS / spec.name
    run.mkdir(parents=True, exist_ok=True)
    sibling = next(
        (
            RUNS / s.name / "dataset.npz"
            for s in SPECS
            if (s.family, s.size, s.n, s.seed) == (spec.family, spec.size, spec.n, spec.seed)
            and s != spec
            and (RUNS / s.name / "dataset.npz").exists()
        ),
        None,
    )
    if sibling is not None and not (run / "dataset.npz").exists():
        atomic_write(run / "dataset.npz", lambda tmp: shutil.copyfile(sibling, tmp))
    start = time.perf_counter()
    pretrain(spec.family, spec.size, spec.n, spec.latent_dim, spec.seed, run, config=TrainConfig(lr=spec.lr))
    print(f"{spec.name}: trained ({time.perf_counter() - start:.0f} s this run)", flush=True)
    Decoder.load(run).save(target, dtype=torch.float16 if spec.float16 else torch.float32)
    shipped = Decoder.load(target)
    dataset = PolicyDataset.load(run / "dataset.npz")
    start = time.perf_counter()
    result = evaluate_latent(shipped, dataset, seed=0, dataset_scores=_dataset_scores(spec, dataset))
    shipped.card["recovery"] = result.record(shipped)
    shipped.card.pop("history", None)  # the per-epoch losses stay in runs/; the card keeps the final ones
    shipped.card.pop("timings_s", None)
    shipped.save(target, dtype=torch.float16 if spec.float16 else torch.float32)
    atomic_write(target / "README.md", lambda tmp: Path(tmp).write_text(_markdown(spec, shipped.card)))
    print(f"{spec.name}: exported, recovery measured in {time.perf_counter() - start:.0f} s")
    print(result.table(), flush=True)


def table() -> str:
    """A markdown table of the finished bundled decoders and their recovery per task."""
    lines = [
        "| name | P | k | dataset | size | recovery per task (measured on the shipped file) |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for spec in sorted(SPECS, key=lambda s: (s.family, s.size, s.latent_dim)):
        card_path = OUT / spec.name / "decoder.json"
        if not card_path.exists():
            lines.append(f"| `{spec.name}` | | {spec.latent_dim} | {spec.n:,} | | not built yet |")
            continue
        card = json.loads(card_path.read_text())
        if "recovery" not in card:
            lines.append(
                f"| `{spec.name}` | {card['num_params']:,} | {spec.latent_dim} | {spec.n:,} | | being measured |"
            )
            continue
        size = (OUT / spec.name / "decoder.safetensors").stat().st_size
        rec = ", ".join(
            f"{t.removeprefix(_title(spec.family)).removesuffix('-v0').lower()} {r:.2f}"
            for t, r in card["recovery"]["tasks"].items()
        )
        lines.append(
            f"| `{spec.name}` | {card['num_params']:,} | {card['latent_dim']} | {card['dataset']['n']:,} | "
            f"{_bytes(size)}{' (float16)' if card['storage'] == 'float16' else ''} | {rec} |"
        )
    return "\n".join(lines)


def _bytes(size: int) -> str:
    return f"{size / 1e6:.1f} MB" if size >= 1e6 else f"{size / 1e3:.0f} kB"


def _title(family: str) -> str:
    """The prefix the family's task ids share, e.g. ``MountainCar``."""
    return os.path.commonprefix(list(load_family(family).tasks))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("names", nargs="*", help="bundled names (default: all, in build order)")
    parser.add_argument("--force", action="store_true", help="re-export and re-measure finished ones")
    parser.add_argument("--table", action="store_true", help="print the markdown table of finished decoders")
    args = parser.parse_args()
    if args.table:
        print(table())
        return
    known = {s.name: s for s in SPECS}
    unknown = [n for n in args.names if n not in known]
    if unknown:
        parser.error(f"unknown names {unknown}; known: {', '.join(known)}")
    for name in args.names or known:
        build(known[name], args.force)


if __name__ == "__main__":
    main()
