"""Run folders that cannot be corrupted or shared: a lock, a manifest of hashes, safe checkpoints.

- **Lock** (:func:`run_lock`): a training process holds an exclusive ``flock`` on
  ``<run>/.lock`` while it writes the folder; a second writer (another process, or the same
  process twice) is refused with :class:`RunLockedError` naming the holder. The lock is the
  kernel's: it goes with the process, so a ``kill -9`` leaves no stale lock.
- **Manifest** (``<run>/manifest.json``): the SHA-256 of the checkpoint while the run is in
  progress and of every file of a finished run (config.json, metrics.csv, policy.pt,
  model_params.npz, done.json). It is checked when a run resumes (the checkpoint) and when a
  finished run is reused (every file); a mismatch raises :class:`ManifestMismatchError`
  naming the file and what to do. A finished run whose manifest is missing, damaged, empty
  or incomplete is never adopted (there is no "legacy" path that re-hashes its files): the
  error names the file and the command that restores or rebuilds the run. A study or a
  notebook reads a finished run's files only through :func:`finished_bytes` (checked
  against the manifest as they are read).
- **Temporary files** of an interrupted write (a ``kill -9`` during a checkpoint) are
  removed when the folder is next opened for training (:func:`run_lock`).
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

from replication.io import (
    ArtifactError,
    StorageError,
    atomic_write_text,
    describe_os_error,
    manifest_files,
    read_verified,
    remove_stale_temporaries,
    sha256_file,
)
from replication.io import read_manifest as _read_manifest

__all__ = ["RunFolderError", "RunLockedError", "ManifestMismatchError", "MANIFEST",
           "FINISHED_FILES", "REQUIRED_FILES", "run_lock", "sha256_file", "read_manifest",
           "check_finished", "check_unfinished", "finished_bytes", "rebuild_hint",
           "record_finished", "save_checkpoint", "load_checkpoint", "retrained_differs"]

MANIFEST = "manifest.json"
FINISHED_FILES = ("config.json", "metrics.csv", "policy.pt", "model_params.npz", "done.json",
                  "policy_eval.csv")
"""Files of a finished run that the manifest covers (model_params.npz only for Dyna-Q)."""
REQUIRED_FILES = ("config.json", "metrics.csv", "policy.pt", "done.json")
"""Files every finished run's manifest must list."""


class RunFolderError(ArtifactError):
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
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:  # a read-only or full data folder, named in one line
        msg = describe_os_error(exc, path)
        if msg is None:
            raise
        raise StorageError(msg, exc.errno) from exc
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
        remove_stale_temporaries(Path(run_dir), min_age_s=0.0)  # the lock is ours: no writer
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------
# Manifest
# --------------------------------------------------------------------------------------




def rebuild_hint(run_dir: Path) -> str:
    """What to do with a run folder whose files cannot be trusted: restore or retrain."""
    run_dir = Path(run_dir)
    return (f"restore the run (a committed one: git checkout -- {run_dir}) or delete the "
            f"folder {run_dir} and train it again ({_RETRAIN})")


_RETRAIN = ("python -m replication study NAME, reproduce or train, whichever made it, trains "
            "what is missing")


def _fix(run_dir: Path, name: str) -> str:
    return (f"restore it (a committed run: git checkout -- {Path(run_dir) / name}) or delete "
            f"the folder {run_dir} and train the run again ({_RETRAIN})")


def read_manifest(run_dir: Path) -> dict[str, Any] | None:
    """The manifest of ``run_dir``, or None if it has none.

    Raises:
        RunFolderError: the manifest is not a readable JSON object.
    """
    run_dir = Path(run_dir)
    try:
        return _read_manifest(run_dir / MANIFEST, f"an unfinished run (with checkpoint.pt) "
                                                  f"restarts once it and checkpoint.pt are "
                                                  f"deleted; a finished one: "
                                                  f"{rebuild_hint(run_dir)}")
    except RunFolderError:
        raise
    except ArtifactError as exc:
        raise RunFolderError(str(exc)) from None


def _write_manifest(run_dir: Path, data: dict[str, Any]) -> None:
    atomic_write_text(Path(run_dir) / MANIFEST, json.dumps(data, indent=2, sort_keys=True))


def _finished_files(run_dir: Path) -> dict[str, str]:
    """The checked ``files`` of a finished run's manifest (every required file listed, and
    every finished file present in the folder listed)."""
    run_dir = Path(run_dir)
    present = tuple(n for n in FINISHED_FILES if (run_dir / n).exists())
    required = tuple(dict.fromkeys(REQUIRED_FILES + present))
    try:
        return manifest_files(run_dir / MANIFEST, rebuild_hint(run_dir), required)
    except ArtifactError as exc:
        raise ManifestMismatchError(str(exc)) from None


def check_finished(run_dir: Path) -> bool:
    """Check every file of a finished run against its manifest.

    Returns:
        True (a run that cannot be checked raises).

    Raises:
        ManifestMismatchError: the manifest is missing, empty or incomplete, or a file is
            missing or differs (the message names it and the command that rebuilds it).
    """
    run_dir = Path(run_dir)
    for name, digest in sorted(_finished_files(run_dir).items()):
        path = run_dir / name
        if not path.exists():
            raise ManifestMismatchError(f"{path} is missing (its manifest lists it); "
                                        f"{_fix(run_dir, name)}")
        if sha256_file(path) != digest:
            raise ManifestMismatchError(f"{path} does not match the hash in {MANIFEST} (the "
                                        f"file is corrupt or was changed); {_fix(run_dir, name)}")
    return True


def finished_bytes(run_dir: Path, name: str) -> bytes:
    """The bytes of file ``name`` of a finished run, checked against its manifest as they
    are read (the one way a study or a notebook reads a run's metrics or ``done.json``).

    Raises:
        ManifestMismatchError: the run's manifest cannot vouch for the file, or the file
            differs from it.
    """
    run_dir = Path(run_dir)
    files = _finished_files(run_dir)
    if name not in files:
        raise ManifestMismatchError(f"{run_dir / MANIFEST} does not list {name}; "
                                    f"{rebuild_hint(run_dir)}")
    try:
        return read_verified(run_dir / name, files[name], _fix(run_dir, name))
    except ArtifactError as exc:
        raise ManifestMismatchError(str(exc)) from None


def retrained_differs(run_dir: Path, redo: Path) -> list[str]:
    """The files in which ``redo``, the finished run ``run_dir`` trained again, differs from
    it: ``policy.pt`` and ``model_params.npz`` to the bit (against ``run_dir``'s manifest;
    one folder having the file and the other not is a difference too), then ``metrics.csv``
    except for its ``wall_time`` column. Empty: the same run.

    Raises:
        ManifestMismatchError: ``run_dir``'s manifest cannot vouch for its files.
    """
    import io

    import pandas as pd

    run_dir, redo = Path(run_dir), Path(redo)
    files = _finished_files(run_dir)
    bad = [name for name in ("policy.pt", "model_params.npz")
           if (name in files) != (redo / name).exists()
           or (name in files and sha256_file(redo / name) != files[name])]
    old, new = (pd.read_csv(io.BytesIO(b)).drop(columns="wall_time") for b in
                (finished_bytes(run_dir, "metrics.csv"), (redo / "metrics.csv").read_bytes()))
    return bad + ([] if old.equals(new) else ["metrics.csv"])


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
    """Write ``obj`` to ``path`` atomically, its hash recorded in the folder's manifest first.

    Raises:
        replication.io.StorageError: the disk is full or the folder not writable (one line
            naming ``path``; torch's own "enforce fail" text hides the cause), no temporary
            file left behind.
    """
    from replication.agents.checkpoint import dump
    from replication.io import StorageError, describe_os_error

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            dump(obj, f)
            f.flush()
            os.fsync(f.fileno())
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        msg = describe_os_error(exc, path)
        if msg is not None:
            raise StorageError(msg, getattr(exc, "errno", None)) from exc
        raise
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
