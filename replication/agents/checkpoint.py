"""Checkpoints that load without unpickling arbitrary objects (the agents' torch state).

:func:`dump` writes an object of dicts, lists, tuples, numbers, strings, numpy arrays and
torch tensors with ``torch.save``; numpy arrays travel as tagged tensors so that
:func:`load` can use ``torch.load(weights_only=True)``, which refuses anything else. The run
folder's manifest and hash checks are :mod:`replication.training.runfolder`'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch

__all__ = ["dump", "load"]


def _to_safe(obj: Any) -> Any:
    """numpy arrays -> tagged tensors, numpy scalars -> Python numbers (weights_only-loadable)."""
    if isinstance(obj, dict):
        return {k: _to_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_safe(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_to_safe(v) for v in obj)
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _from_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__ndarray__"}:
            return obj["__ndarray__"].numpy()
        return {k: _from_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_safe(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_from_safe(v) for v in obj)
    return obj


def dump(obj: Any, fh: BinaryIO) -> None:
    """Write ``obj`` to the open binary file ``fh``."""
    torch.save(_to_safe(obj), fh)


def load(path: Path) -> Any:
    """Read an object written by :func:`dump` (``weights_only=True``: no arbitrary code)."""
    return _from_safe(torch.load(Path(path), map_location="cpu", weights_only=True))
