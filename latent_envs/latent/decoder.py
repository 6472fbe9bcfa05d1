"""``Decoder``: a trained latent space ``g: Z -> Theta``, saved as safetensors + a JSON card.

On disk a decoder is two files side by side, ``decoder.safetensors`` (the decoder network, the
parameter standardisation and the training codes' statistics) and ``decoder.json`` (the card:
family, size, P, k, dataset recipe, training configuration and losses, package version, and
the measured performance recovery once evaluated).
"""

from __future__ import annotations

import copy
import functools
import json
import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from .._checks import check_integer
from .._io import atomic_write, read_json
from ..device import Device, resolve_device
from ..envs.family import Family, resolve_family
from ..rollout.policies import MLPPolicyFamily, policy_family

WEIGHTS, CARD = "decoder.safetensors", "decoder.json"
FORMAT = "latent-envs-decoder/1"
#: Readings of the paper's "interquartile range for each dimension" (see docs/pretraining.md)
BOXES = ("minmax", "tukey", "iqr")
DEFAULT_BOX = "minmax"
_STORAGE = {torch.float32: "float32", torch.float16: "float16"}
#: the safetensors types a decoder's tensors may have
_FLOATS = ("F16", "F32", "F64")


#: the largest latent dimension accepted (from arguments or files)
MAX_LATENT_DIM = 1024


def decoder_network(latent_dim: int, num_params: int) -> nn.Sequential:
    """The decoder ``k -> 10 (ELU) -> 25 -> P`` (to standardised parameters); a saved
    :class:`Decoder` holds its weights."""
    return nn.Sequential(nn.Linear(latent_dim, 10), nn.ELU(), nn.Linear(10, 25), nn.Linear(25, num_params))


class Decoder:
    """Maps ``(n, k)`` latent codes to ``(n, P)`` policy parameters of one policy family.

    Args:
        network: the decoder ``k -> 10 (ELU) -> 25 -> P`` (standardised parameters).
        mean, std: the parameter standardisation it undoes.
        codes_quantiles: ``(5, k)`` min, Q1, median, Q3, max of the training codes.
        card: metadata (see :data:`CARD`); needs ``family`` and ``size``, and for an env outside
            the catalogue ``env``, its :class:`~latent_envs.envs.gym_family.GymFamily` as JSON.

    A decoder is a frozen artefact: :meth:`decode` uses a float64 copy of ``network`` taken here.
    """

    def __init__(self, network: nn.Sequential, mean: torch.Tensor, std: torch.Tensor,
                 codes_quantiles: torch.Tensor, card: Mapping[str, Any]):
        self.network = network.eval()
        self._network64 = copy.deepcopy(network).double().eval()
        self.mean, self.std = mean.float(), std.float()
        self.codes_quantiles = codes_quantiles.double()
        self.card = dict(card)
        self.family: MLPPolicyFamily = policy_family(card_family(card), card["size"])
        self.latent_dim = int(network[0].in_features)
        if network[-1].out_features != self.family.num_params:
            raise ValueError(
                f"decoder outputs {network[-1].out_features} parameters; {self.family!r} has {self.family.num_params}"
            )

    def __repr__(self) -> str:
        return f"Decoder({self.card['family']}-{self.card['size']}, k={self.latent_dim}, P={self.family.num_params})"

    def latent_box(self, reading: str = DEFAULT_BOX) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of the training codes per dimension: ``"minmax"`` (their range),
        ``"iqr"`` ([Q1, Q3]) or ``"tukey"`` ([Q1 - 1.5 IQR, Q3 + 1.5 IQR], within the range)."""
        q = self.codes_quantiles.numpy()
        if reading == "minmax":
            return q[0].copy(), q[4].copy()
        if reading == "iqr":
            return q[1].copy(), q[3].copy()
        if reading == "tukey":
            iqr = q[3] - q[1]
            return np.maximum(q[1] - 1.5 * iqr, q[0]), np.minimum(q[3] + 1.5 * iqr, q[4])
        raise ValueError(f"unknown latent box {reading!r}; known: {', '.join(BOXES)}")

    def decode(self, z: np.ndarray | torch.Tensor, device: Device = "cpu") -> np.ndarray:
        """Policy parameters ``(n, P)`` float32 for codes ``(n, k)`` (or ``(P,)`` for ``(k,)``).

        Computed in float64 and rounded: float32 matrix products round differently for
        different batch sizes, and one ulp of a weight can change a whole episode. ``device``
        is where (see :mod:`latent_envs.device`), in float64 there too: a GPU's float64 sums
        may differ from the CPU's in their last bits, so that, rarely, a weight rounds to the
        neighbouring float32.
        """
        if isinstance(z, torch.Tensor):  # a tensor that needs gradients, or lives on a GPU
            z = z.detach().cpu()
        codes = torch.as_tensor(np.asarray(z, dtype=np.float32))
        single = codes.ndim == 1
        codes = codes.unsqueeze(0) if single else codes
        if codes.ndim != 2 or codes.shape[1] != self.latent_dim:
            raise ValueError(
                f"latent codes must have shape (n, {self.latent_dim}) or ({self.latent_dim},), got {tuple(np.shape(z))}"
            )
        if not torch.isfinite(codes).all():
            raise ValueError("latent codes contain NaN or inf")
        device = resolve_device(device)
        network = self._network64 if device.type == "cpu" else copy.deepcopy(self._network64).to(device)
        std, mean = self.std.double().to(device), self.mean.double().to(device)
        with torch.no_grad():  # in float64, so that a code decodes the same alone or in any batch
            out = (network(codes.double().to(device)) * std + mean).float().cpu().numpy()
        return out[0] if single else out

    def decode_torch(self, z: torch.Tensor) -> torch.Tensor:
        """Differentiable decode of ``(n, k)`` codes."""
        return self.network(z) * self.std + self.mean

    @property
    def storage(self) -> torch.dtype:
        """The dtype of the weights file it was loaded from or last saved to (float32 if neither)."""
        return {name: dtype for dtype, name in _STORAGE.items()}[self.card.get("storage", "float32")]

    # -- files ----------------------------------------------------------------------------------
    def save(self, folder: str | os.PathLike, dtype: torch.dtype = torch.float32) -> Path:
        """Write ``decoder.safetensors`` and ``decoder.json`` into ``folder`` (atomically each).

        ``dtype=torch.float16`` halves the file (the network and the standardisation are
        stored rounded; a loaded decoder holds float32 weights either way).
        """
        if dtype not in _STORAGE:
            raise ValueError(f"storage dtype must be one of {', '.join(_STORAGE.values())}, got {dtype}")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tensors = {f"network.{k}": v.to(dtype).contiguous() for k, v in self.network.state_dict().items()}
        tensors.update(
            mean=self.mean.to(dtype).contiguous(),
            std=self.std.to(dtype).contiguous(),
            codes_quantiles=self.codes_quantiles.contiguous(),
        )
        lost = [name for name, t in tensors.items() if not torch.isfinite(t).all()] + (
            ["std (a zero)"] if (tensors["std"] <= 0).any() else [])
        if lost:
            raise ValueError(f"the decoder does not fit in {_STORAGE[dtype]}: {', '.join(lost)} would not read "
                             "back (save it as float32)")
        atomic_write(folder / WEIGHTS, lambda tmp: save_file(tensors, tmp, metadata={"format": FORMAT}))
        return self._write_card(folder, _STORAGE[dtype])

    def save_card(self, folder: str | os.PathLike) -> Path:
        """Rewrite only ``decoder.json`` in ``folder``, beside the weights this decoder was loaded
        from or saved to (e.g. after recording an evaluation in ``card["recovery"]``): the
        weights file, float16 or float32, stays as it is."""
        return self._write_card(Path(folder), self.card.get("storage", _STORAGE[torch.float32]))

    def _write_card(self, folder: Path, storage: str) -> Path:
        card = {
            "format": FORMAT,
            **self.card,
            "latent_dim": self.latent_dim,
            "num_params": self.family.num_params,
            "storage": storage,
        }
        card["format"] = FORMAT  # whatever the card held: the format this writes
        atomic_write(
            folder / CARD, lambda tmp: Path(tmp).write_text(json.dumps(card, indent=2, default=_jsonable) + "\n")
        )
        self.card = {k: v for k, v in card.items() if k != "format"}
        return folder

    @classmethod
    def load(cls, path: str | os.PathLike) -> Decoder:
        """Load from a folder holding the two files (e.g. ``pretrain``'s output) or either file."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no decoder at {path}")
        if path.is_file() and path.name not in (WEIGHTS, CARD):
            raise ValueError(f"{path}: a decoder is a folder with {WEIGHTS} and {CARD}, or one of those files")
        folder = path if path.is_dir() else path.parent
        weights, card_file = folder / WEIGHTS, folder / CARD
        for f in (weights, card_file):
            if not f.is_file():
                raise FileNotFoundError(f"{folder}: no {f.name} (a decoder is {WEIGHTS} + {CARD})")
        card = read_json(card_file, "decoder card")
        if not isinstance(card, dict) or card.get("format") != FORMAT:
            raise ValueError(f"{card_file}: not a {FORMAT} card")
        missing = [k for k in ("family", "size", "latent_dim", "num_params") if k not in card]
        if missing:
            raise ValueError(f"{card_file}: card lacks {', '.join(missing)}")
        if not all(isinstance(card[k], str) for k in ("family", "size")):
            raise ValueError(f"{card_file}: family and size must be strings")
        try:
            k = check_integer("latent_dim", card["latent_dim"], 1, MAX_LATENT_DIM + 1)
            p = check_integer("num_params", card["num_params"], 1)
            if card.get("storage", "float32") not in _STORAGE.values():
                raise ValueError(f"storage must be one of {', '.join(_STORAGE.values())}, got {card['storage']!r}")
            family = policy_family(card_family(card), card["size"])
        except ValueError as error:
            raise ValueError(f"{card_file}: {error}") from None
        if family.num_params != p:
            raise ValueError(f"{card_file}: card says P = {p}, but {family!r} has {family.num_params} parameters")
        with torch.device("meta"):  # the shapes the card asks for, without allocating them
            shapes = {f"network.{key}": tuple(v.shape) for key, v in decoder_network(k, p).state_dict().items()}
        shapes.update(mean=(p,), std=(p,), codes_quantiles=(5, k))
        try:  # the header first (names, types, shapes), checked against the file's size: nothing allocated yet
            with safe_open(weights, framework="pt") as f:
                header = {name: (f.get_slice(name).get_dtype(), tuple(f.get_slice(name).get_shape()))
                          for name in f.keys()}  # noqa: SIM118 (a safe_open handle is not a mapping)
        except (SafetensorError, OSError, ValueError) as error:
            raise ValueError(f"{weights}: corrupt or truncated weights ({error})") from None
        wrong = [name for name, shape in shapes.items() if name not in header or header[name][1] != shape]
        if wrong:
            raise ValueError(f"{weights}: weights do not match the card (k = {k}, P = {p}): "
                             f"{', '.join(wrong)} missing or of another shape")
        odd = [f"{name} ({dtype})" for name, (dtype, _) in header.items() if dtype not in _FLOATS] + sorted(
            f"{name} (not a decoder's)" for name in set(header) - set(shapes))
        if odd:
            raise ValueError(f"{weights}: {', '.join(odd)}: a decoder holds only its network, mean, std and "
                             "codes_quantiles, as float16, float32 or float64")
        try:
            tensors = load_file(weights)
        except (SafetensorError, OSError, ValueError) as error:
            raise ValueError(f"{weights}: corrupt or truncated weights ({error})") from None
        network = decoder_network(k, p)
        network.load_state_dict({key.removeprefix("network."): tensors[key] for key in shapes
                                 if key.startswith("network.")})
        if not all(torch.isfinite(t).all() for t in tensors.values()):
            raise ValueError(f"{weights}: weights contain NaN or inf")
        if not (tensors["std"] > 0).all():
            raise ValueError(f"{weights}: the parameter standard deviations must be positive")
        if not (tensors["codes_quantiles"].diff(dim=0) >= 0).all():
            raise ValueError(f"{weights}: codes_quantiles must ascend (min, Q1, median, Q3, max)")
        card.pop("format")
        return cls(network, tensors["mean"].float(), tensors["std"].float(), tensors["codes_quantiles"], card)


def card_family(card: Mapping[str, Any]) -> Family:
    """The family a decoder card names: a catalogue name, or the GymFamily of its ``env`` entry
    (read as data: nothing it names is imported)."""
    return resolve_family(card["env"] if "env" in card else card["family"])


def _jsonable(value: Any) -> Any:
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# -- bundled decoders ---------------------------------------------------------------------------
BUNDLE = "latent_envs.pretrained"


def list_pretrained() -> list[str]:
    """Names of the bundled decoders, ``<family>-<size>-<k>d`` (e.g. ``"hopper-medium-8d"``)."""
    return list(_bundled_names())


@functools.cache
def _bundled_names() -> tuple[str, ...]:
    """The bundle's folders that hold a decoder, read once: package data does not change while it runs."""
    root = resources.files(BUNDLE)
    return tuple(sorted(d.name for d in root.iterdir() if d.is_dir() and d.joinpath(CARD).is_file()))


def is_bundled(decoder: object) -> bool:
    """Whether ``decoder`` is the exact name of a bundled decoder (on any filesystem's case rules)."""
    return isinstance(decoder, str) and decoder in _bundled_names()


def load_decoder(decoder: str | os.PathLike | Decoder) -> Decoder:
    """A :class:`Decoder` from a bundled name (see :func:`list_pretrained`) or a path (a
    ``pretrain`` output folder or one of its decoder files); a ``Decoder`` is returned as is.
    A bundled name always means the bundled decoder, whatever the working folder holds
    (``./<name>`` is a folder of that name)."""
    if isinstance(decoder, Decoder):
        return decoder
    if not isinstance(decoder, (str, os.PathLike)):
        raise TypeError(f"decoder must be a bundled name, a path or a Decoder, not {type(decoder).__name__} "
                        f"({decoder!r}); bundled: {', '.join(list_pretrained())}")
    if is_bundled(decoder):
        with resources.as_file(resources.files(BUNDLE).joinpath(decoder)) as folder:
            return Decoder.load(folder)
    if isinstance(decoder, str) and os.sep not in decoder and "/" not in decoder and not Path(decoder).exists():
        raise ValueError(f"unknown decoder {decoder!r}: neither a bundled name ({', '.join(list_pretrained())}) "
                         "nor a path")
    return Decoder.load(decoder)
