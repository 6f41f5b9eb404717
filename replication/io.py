"""Atomic file writes: a result file is complete or absent, never half-written."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pandas is imported by the caller that has a DataFrame
    import pandas as pd

__all__ = ["sha256_file", "repo_root", "umask", "atomic_path", "atomic_write_text",
           "atomic_write_json", "atomic_to_csv"]


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def repo_root() -> Path:
    """The repository's root folder (the one holding ``replication/``, ``data/``,
    ``notebooks/``)."""
    return Path(__file__).resolve().parent.parent


def umask() -> int:
    """The process's file-creation mask (read without changing it where Linux allows)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; on success it is fsynced and moved onto
    ``path`` (``os.replace``), on any error removed: ``path`` is complete or absent.

    The project's one way to write a file atomically: the text writers below, the training
    metrics, the model parameters, the checkpoints and SUMO's warm-up states all use it.
    The file gets the permissions a plain ``open`` would give (0666 minus the umask), not the
    private 0600 of a temporary file.

    Example::

        with atomic_path(run_dir / "model_params.npz") as tmp:
            np.savez(tmp, **params)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix,
                                dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask())
        with open(tmp, "rb+") as fh:  # the data reach the disk before the name does
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=str))


def atomic_to_csv(df: pd.DataFrame, path: Path) -> Path:
    """Write a DataFrame as CSV (no index), atomically."""
    return atomic_write_text(path, df.to_csv(index=False))
