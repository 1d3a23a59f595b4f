"""An agent's weights on disk: safetensors, either full (as trained, float32) or compact (float16).

A *compact* file is what a shipped policy carries (:mod:`lmag_core.policies.shipped`): float16 halves the bytes and
changes a Q-value by about 1e-3 of its size, far below the gaps between actions that a trained agent acts on
(the shipped policy's own evaluation is what the registry records). Loading copies the float16 values into
the network's float32 parameters, so the agent computes in float32 either way.

:func:`load_exactly` refuses a file whose tensor names differ from the ones the agent's config builds, with a
one-line :class:`~lmag_core.errors.RunFileError` that names the file and the keys.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import torch
from torch import nn

from lmag_core.errors import RunFileError

COMPACT_DTYPE = torch.float16
COMPACT_MAX = float(torch.finfo(COMPACT_DTYPE).max)  # 65504: beyond it a float16 is inf
SHOWN_KEYS = 3  # keys named in an error line; the rest are counted


def save_weights(tensors: dict[str, torch.Tensor], path: str | Path, compact: bool = False,
                 exact: Iterable[str] = ()) -> Path:
    """Write ``tensors`` to ``path``; ``compact`` stores floating tensors as float16, except those in ``exact``.

    ``exact`` is for buffers such as an input standardisation's mean and std: few values, and a rounded mean
    would shift every input the head reads.

    A compact copy of a value beyond float16's range would become inf: that raises ValueError naming the
    tensors, so nothing is written that would not act like the original.
    """
    from safetensors.torch import save_file

    tensors = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    if compact:
        beyond = [k for k, v in tensors.items()
                  if v.is_floating_point() and v.numel() and float(v.abs().max()) > COMPACT_MAX]
        if beyond:
            raise ValueError(f"{_names(beyond)} hold values beyond float16's range (±{COMPACT_MAX:g}), "
                             "so a float16 copy would not act like the agent")
        exact = set(exact)
        tensors = {k: v.to(COMPACT_DTYPE) if v.is_floating_point() and k not in exact else v
                   for k, v in tensors.items()}
    path = Path(path)
    save_file(tensors, path)
    return path


def load_exactly(module: nn.Module, path: str | Path, keys: Iterable[str], todo: str) -> None:
    """Load the tensors in ``path`` into ``module``: exactly ``keys`` (state-dict names), no more, no fewer.

    ``keys`` may be a part of the state dict (a compact LM file holds only what training changed); the rest
    of ``module`` keeps the values it was built with. Tensors are copied into the existing parameters, so
    float16 values land in float32 ones.
    """
    from safetensors.torch import load_file

    path = Path(path)
    tensors = load_file(path)
    keys = set(keys)
    missing, extra = sorted(keys - set(tensors)), sorted(set(tensors) - keys)
    if missing:
        raise RunFileError(path, f"lacks {_names(missing)}, which the agent's config needs", todo)
    if extra:
        raise RunFileError(path, f"holds {_names(extra)}, which the agent's config does not have", todo)
    module.load_state_dict(tensors, strict=keys == set(module.state_dict()))


def _names(keys: list[str]) -> str:
    shown = ", ".join(keys[:SHOWN_KEYS])
    return shown + (f" and {len(keys) - SHOWN_KEYS} more" if len(keys) > SHOWN_KEYS else "")
