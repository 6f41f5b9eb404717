"""Run folders that cannot be corrupted or shared: a lock, a manifest of hashes, safe checkpoints.

- **Lock** (:func:`run_lock`): a training process holds an exclusive ``flock`` on
  ``<run>/.lock`` while it writes the folder; a second writer (another process, or the same
  process twice) is refused with :class:`RunLockedError` naming the holder. The lock is the
  kernel's: it goes with the process, so a ``kill -9`` leaves no stale lock.
- **Manifest** (``<run>/manifest.json``): the SHA-256 of the checkpoint while the run is in
  progress and of every file of a finished run (config.json, metrics.csv, policy.pt,
  model_params.npz, done.json). It is checked when a run resumes (the checkpoint) and when a
  finished run is reused (every file); a mismatch raises :class:`ManifestMismatchError`
  naming the file and what to do. A finished run without a manifest (the committed runs made
  before manifests existed) is *legacy*: on its first reuse its files are checked to load
  and its manifest is written from them.
- **Checkpoints** (:func:`save_checkpoint`, :func:`load_checkpoint`): torch files loaded with
  ``weights_only=True``, so a crafted file cannot execute code; numpy arrays are stored as
  tensors. A checkpoint is written in two phases (its new hash is added to the manifest
  before the file replaces the old one), so a kill at any point leaves a checkpoint whose
  hash the manifest accepts.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from replication.io import atomic_write_text, sha256_file

__all__ = ["RunFolderError", "RunLockedError", "ManifestMismatchError", "MANIFEST",
           "FINISHED_FILES", "run_lock", "sha256_file", "read_manifest", "check_finished",
           "check_unfinished",
           "record_finished", "save_checkpoint", "load_checkpoint"]

MANIFEST = "manifest.json"
FINISHED_FILES = ("config.json", "metrics.csv", "policy.pt", "model_params.npz", "done.json",
                  "policy_eval.csv")
"""Files of a finished run that the manifest covers (model_params.npz only for Dyna-Q)."""


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as it is; the message names the file and the fix."""


class RunLockedError(RunFolderError):
    """Another writer holds the run folder."""


class ManifestMismatchError(RunFolderError):
    """A file of a run folder differs from the hash its manifest recorded."""


# --------------------------------------------------------------------------------------
# Lock
# --------------------------------------------------------------------------------------


@contextlib.contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """Hold the exclusive lock of ``run_dir`` (non-blocking).

    Raises:
        RunLockedError: another process (or another call in this one) holds it.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX: no lock
        yield
        return
    path = Path(run_dir) / ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            raise RunLockedError(
                f"run folder {run_dir} is in use by another training process ({holder}); "
                f"wait for it to finish or stop it, then run again (one writer per run "
                f"folder)") from None
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {stamp}".encode(),
                  0)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------
# Manifest
# --------------------------------------------------------------------------------------




def read_manifest(run_dir: Path) -> dict[str, Any] | None:
    """The manifest of ``run_dir``, or None if it has none.

    Raises:
        RunFolderError: the manifest is not valid JSON.
    """
    path = Path(run_dir) / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path} is damaged ({exc}); delete it (a finished run's "
                             f"manifest is then rebuilt on its next use, an unfinished run "
                             f"must also delete checkpoint.pt)") from None
    return data


def _write_manifest(run_dir: Path, data: dict[str, Any]) -> None:
    atomic_write_text(Path(run_dir) / MANIFEST, json.dumps(data, indent=2, sort_keys=True))


def _fix(run_dir: Path, name: str) -> str:
    return (f"restore it (for a committed run: git checkout -- {Path(run_dir) / name}) or "
            f"delete the folder {run_dir} to retrain the run")


def check_finished(run_dir: Path) -> bool:
    """Check every file of a finished run against its manifest.

    Returns:
        True if checked, False for a legacy run without a manifest (see
        :func:`record_finished`).

    Raises:
        ManifestMismatchError: a file is missing or differs (the message names it).
    """
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    files = (manifest or {}).get("files")
    if not isinstance(files, dict):
        return False
    for name, digest in sorted(files.items()):
        path = run_dir / name
        if not path.exists():
            raise ManifestMismatchError(f"{path} is missing (its manifest lists it); "
                                        f"{_fix(run_dir, name)}")
        if sha256_file(path) != digest:
            raise ManifestMismatchError(f"{path} does not match the hash in {MANIFEST} (the "
                                        f"file is corrupt or was changed); {_fix(run_dir, name)}")
    return True


def check_unfinished(run_dir: Path) -> None:
    """Refuse to train in a folder whose manifest records a finished run but lacks done.json.

    (A kill between the manifest and done.json leaves the checkpoint, which resumes.)

    Raises:
        ManifestMismatchError: done.json was deleted from a finished run.
    """
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    if (manifest and isinstance(manifest.get("files"), dict)
            and not (run_dir / "checkpoint.pt").exists()):
        raise ManifestMismatchError(f"{run_dir / 'done.json'} is missing (its manifest lists "
                                    f"it: the run is finished); {_fix(run_dir, 'done.json')}")


def record_finished(run_dir: Path, extra: dict[str, str] | None = None) -> None:
    """Write the manifest of a finished run from its files (plus ``extra`` precomputed hashes).

    Raises:
        RunFolderError: policy.pt is missing (the run is not finished).
    """
    run_dir = Path(run_dir)
    if not (run_dir / "policy.pt").exists() and "policy.pt" not in (extra or {}):
        raise RunFolderError(f"{run_dir / 'policy.pt'} is missing although the run is marked "
                             f"finished; delete {run_dir / 'done.json'} to finish the run again, "
                             f"or the folder to retrain it")
    files = {name: sha256_file(run_dir / name) for name in FINISHED_FILES
             if (run_dir / name).exists()}
    files.update(extra or {})
    manifest = read_manifest(run_dir) or {}
    manifest.update(version=1, files=files)
    _write_manifest(run_dir, manifest)


# --------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------


def _accepted(manifest: dict[str, Any]) -> list[str]:
    """The checkpoint hashes a manifest accepts (a list of hex strings; anything else: none)."""
    value = manifest.get("checkpoint")
    return [h for h in value if isinstance(h, str)] if isinstance(value, list) else []


def save_checkpoint(obj: Any, path: Path) -> None:
    """Write ``obj`` to ``path`` atomically, its hash recorded in the folder's manifest first."""
    from replication.agents.checkpoint import dump

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        dump(obj, f)
        f.flush()
        os.fsync(f.fileno())
    digest = sha256_file(tmp)
    manifest = read_manifest(path.parent) or {}
    current = [h for h in _accepted(manifest)[:1] if path.exists()]
    manifest["checkpoint"] = [digest, *current]  # either file is accepted until the swap
    _write_manifest(path.parent, manifest)
    os.replace(tmp, path)
    manifest["checkpoint"] = [digest]
    _write_manifest(path.parent, manifest)


def load_checkpoint(path: Path) -> Any:
    """Load a checkpoint written by :func:`save_checkpoint`, after checking its hash.

    Raises:
        ManifestMismatchError: the file is not the one the manifest recorded.
        RunFolderError: it cannot be loaded without unpickling arbitrary objects.
    """
    from replication.agents.checkpoint import load

    path = Path(path)
    fix = (f"delete {path} to restart the run from its first step (or delete the folder "
           f"{path.parent})")
    accepted = _accepted(read_manifest(path.parent) or {})
    if not accepted:
        raise ManifestMismatchError(f"{path} has no hash in {path.parent / MANIFEST} (written "
                                    f"by an older version, or the manifest was lost); {fix}")
    if sha256_file(path) not in accepted:
        raise ManifestMismatchError(f"{path} does not match the hash in {MANIFEST} (the file "
                                    f"is corrupt or was changed); {fix}")
    try:
        return load(path)
    except Exception as exc:  # noqa: BLE001 - any failure means the file is unusable
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RunFolderError(f"{path} cannot be loaded safely ({first}); {fix}") from None
