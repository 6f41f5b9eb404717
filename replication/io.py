"""Atomic file writes and verified reads: a result file is complete or absent, never
half-written, and a reused file is read only through its manifest.

- **Writes** (:func:`atomic_path` and the writers built on it): a temporary file beside the
  target, fsynced and renamed onto it; :func:`remove_stale_temporaries` removes the ones an
  interrupted write (a ``kill -9``, a full disk) left behind, on the next start.
- **Verified reads** (:func:`read_verified`, :func:`verify_manifest`): every artifact a later
  step reuses (a finished run's files, the paper's numbers, ...) is listed with its SHA-256 in
  a manifest (:func:`write_manifest`, ``{"version": 1, "files": {name: sha256}}``) and read
  only through these functions. A missing, empty or mismatching manifest is never adopted:
  :class:`ArtifactError` names the file, what is wrong and the command that restores or
  rebuilds it. There is no path that trusts files by hashing them as they are.
- **Machine errors** (:func:`describe_os_error`): a full disk, a read-only or missing folder,
  or a data folder that is a file, in one line naming the cause and the path.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pandas is imported by the caller that has a DataFrame
    import pandas as pd

__all__ = ["sha256_file", "sha256_bytes", "repo_root", "umask", "atomic_path",
           "atomic_write_text", "atomic_write_json", "shown_path", "atomic_to_csv", "ArtifactError",
           "MANIFEST", "read_manifest", "manifest_files", "write_manifest", "read_verified",
           "verify_manifest", "verified_bytes", "read_paper_numbers", "PAPER_NUMBERS",
           "remove_stale_temporaries", "describe_os_error",
           "StorageError"]

MANIFEST = "manifest.json"
"""The default name of a folder's manifest."""

_HEX64 = re.compile(r"[0-9a-f]{64}")


class ArtifactError(RuntimeError):
    """A reused file that is missing, damaged or differs from its manifest.

    The message names the file, what is wrong and the one command that restores or
    rebuilds it; nothing is adopted.
    """


class StorageError(OSError):
    """The machine cannot store a file (full disk, read-only or missing folder, a path
    that is a file): one line naming the cause and the path (:func:`describe_os_error`)."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.errno = code  # type: ignore[misc]

    def __str__(self) -> str:
        return self.message


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def repo_root() -> Path:
    """The repository's root folder (the one holding ``replication/``, ``data/``,
    ``notebooks/``)."""
    return Path(__file__).resolve().parent.parent


def shown_path(path: Path) -> str:
    """``path`` as a message shows it: relative to the repository when inside it (the
    command to restore it is then the same on every machine), else as given."""
    path = Path(path)
    try:
        return str(path.resolve().relative_to(repo_root()))
    except (ValueError, OSError):
        return str(path)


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
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix,
                                    dir=path.parent)
    except OSError as exc:
        raise _storage_error(exc, path) from exc
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask())
        with open(tmp, "rb+") as fh:  # the data reach the disk before the name does
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, Exception) and not isinstance(exc, StorageError):
            msg = describe_os_error(exc, path)
            if msg is not None:  # a full disk or a read-only folder, named in one line
                raise StorageError(msg, getattr(exc, "errno", None)) from exc
        raise


def _storage_error(exc: OSError, path: Path) -> OSError:
    """``exc`` as a :class:`StorageError` when it is the machine's (else ``exc`` itself)."""
    if isinstance(exc, StorageError):
        return exc
    msg = describe_os_error(exc, path)
    return StorageError(msg, exc.errno) if msg is not None else exc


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


# --------------------------------------------------------------------------------------
# Manifests and verified reads
# --------------------------------------------------------------------------------------


def read_manifest(path: Path, fix: str) -> dict[str, Any] | None:
    """The manifest at ``path`` as a dict, or None if there is none.

    Args:
        path: the manifest file.
        fix: what to do, appended to the error (e.g. ``"restore it: git checkout -- ..."``).

    Raises:
        ArtifactError: it is not a readable JSON object.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path} cannot be read ({_first_line(exc)}); {fix}") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ArtifactError(f"{path} is damaged (not valid JSON: {_first_line(exc)}); "
                            f"{fix}") from None
    if not isinstance(data, dict):
        raise ArtifactError(f"{path} is damaged (not a JSON object); {fix}")
    return data


def manifest_files(path: Path, fix: str, required: tuple[str, ...] = ()) -> dict[str, str]:
    """The ``files`` of the manifest at ``path``: ``{name: sha256}``, checked in form.

    Args:
        path: the manifest file.
        fix: what to do, appended to every error.
        required: names the manifest must list.

    Raises:
        ArtifactError: the manifest is missing, damaged, lists no files, lists a file with
            something else than a SHA-256, or does not list a required one.
    """
    path = Path(path)
    data = read_manifest(path, fix)
    if data is None:
        raise ArtifactError(f"{path} is missing: the files it should vouch for are not "
                            f"trusted without it (never adopted by hashing them as they "
                            f"are); {fix}")
    files = data.get("files")
    if not isinstance(files, dict) or not files:
        raise ArtifactError(f"{path} lists no files (an empty or removed file list is never "
                            f"adopted); {fix}")
    for name, digest in files.items():
        if (not isinstance(name, str) or "/" in name or name in ("", ".", "..")
                or not isinstance(digest, str) or not _HEX64.fullmatch(digest)):
            raise ArtifactError(f"{path} is damaged (entry {name!r}: {digest!r} is not a "
                                f"file name and a SHA-256); {fix}")
    missing = [n for n in required if n not in files]
    if missing:
        raise ArtifactError(f"{path} does not list {', '.join(missing)} (an incomplete "
                            f"manifest is never adopted); {fix}")
    return dict(files)


def write_manifest(folder: Path, names: tuple[str, ...] | list[str],
                   manifest: str = MANIFEST, extra: dict[str, Any] | None = None
                   ) -> dict[str, str]:
    """Write ``folder/manifest`` with the SHA-256 of each of ``names`` (atomically).

    Args:
        folder: the folder holding the files.
        names: file names inside ``folder`` (each must exist).
        manifest: the manifest's file name.
        extra: further top-level entries of the manifest (e.g. a ``"rebuild"`` command).

    Returns:
        The ``files`` written.
    """
    folder = Path(folder)
    files = {name: sha256_file(folder / name) for name in names}
    atomic_write_json(folder / manifest, {**(extra or {}), "version": 1, "files": files})
    return files


def read_verified(path: Path, digest: str, fix: str) -> bytes:
    """The bytes of ``path``, read once and checked against ``digest`` (the one read path of
    a reused file: what is returned is what was hashed).

    Raises:
        ArtifactError: the file is missing, unreadable or differs from ``digest``.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ArtifactError(f"{path} is missing (its manifest lists it); {fix}") from None
    except OSError as exc:
        raise ArtifactError(f"{path} cannot be read ({_first_line(exc)}); {fix}") from None
    if sha256_bytes(data) != digest:
        raise ArtifactError(f"{path} does not match the hash in its manifest (the file is "
                            f"damaged or was edited; an edit is never adopted); {fix}")
    return data


def verified_bytes(path: Path, fix: str, manifest: str = MANIFEST) -> bytes:
    """The bytes of ``path``, checked against its entry in the manifest beside it.

    Raises:
        ArtifactError: the manifest is missing, damaged or does not list the file, or the
            file is missing or differs from its entry.
    """
    path = Path(path)
    files = manifest_files(path.parent / manifest, fix, required=(path.name,))
    return read_verified(path, files[path.name], fix)


PAPER_NUMBERS = Path("data") / "paper" / "numbers.json"
"""The paper's numbers (the repository's, relative to :func:`repo_root`), with
``data/paper/manifest.json`` beside it."""

_PAPER_FIX = ("restore it: git checkout -- data/paper/numbers.json data/paper/manifest.json "
              "(a deliberate change of a paper value records it with python -c \"from "
              "replication.io import write_manifest; write_manifest('data/paper', "
              "['numbers.json'])\" and is reviewed in the diff of the report's text)")


def read_paper_numbers(path: Path | None = None) -> dict[str, dict[str, Any]]:
    """The paper's numbers by id, read through ``data/paper/manifest.json``.

    A changed value does not silently rewrite the report's text: the file no longer matches
    its manifest and the error names it.

    Raises:
        ArtifactError: the file is missing, damaged, edited or not a list of numbers with
            ids (the message names it and the command that restores it).
    """
    path = Path(path) if path is not None else repo_root() / PAPER_NUMBERS
    data = verified_bytes(path, _PAPER_FIX)
    try:
        numbers = json.loads(data)["numbers"]
        out = {n["id"]: n for n in numbers}
        if not all(isinstance(k, str) and isinstance(v, dict) for k, v in out.items()):
            raise TypeError("an id that is not a string")
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path} is damaged ({_first_line(exc)}); {_PAPER_FIX}") from None
    return out


def verify_manifest(folder: Path, fix: str, manifest: str = MANIFEST,
                    required: tuple[str, ...] = ()) -> dict[str, str]:
    """Check every file the manifest of ``folder`` lists; return its ``files``.

    Raises:
        ArtifactError: see :func:`manifest_files` and :func:`read_verified`.
    """
    folder = Path(folder)
    files = manifest_files(folder / manifest, fix, required)
    for name, digest in sorted(files.items()):
        path = folder / name
        if not path.is_file():
            raise ArtifactError(f"{path} is missing (its manifest lists it); {fix}")
        if sha256_file(path) != digest:
            raise ArtifactError(f"{path} does not match the hash in {folder / manifest} (the "
                                f"file is damaged or was edited; an edit is never adopted); "
                                f"{fix}")
    return files


# --------------------------------------------------------------------------------------
# Temporary files of interrupted writes, and the machine's errors
# --------------------------------------------------------------------------------------

_TEMP = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp")  # atomic_path's mkstemp names
_TEMP_PID = re.compile(r"^\..+\.tmp(\d+)$")  # save_checkpoint's ``.<name>.tmp<pid>``


def remove_stale_temporaries(folder: Path, min_age_s: float = 60.0,
                             recursive: bool = False) -> list[Path]:
    """Remove the temporary files an interrupted write left in ``folder`` (and, with
    ``recursive``, in its subfolders).

    A file named as :func:`atomic_path` names its temporaries is removed once it is older
    than ``min_age_s`` (a younger one may belong to a write under way in another process);
    a checkpoint's ``.<name>.tmp<pid>`` is removed when process ``pid`` no longer runs.

    Returns:
        The removed paths.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        if recursive:
            entries = [Path(d) / n for d, _, names in os.walk(folder) for n in names]
        else:
            entries = list(folder.iterdir())
    except OSError:
        return removed
    now = time.time()
    for path in entries:
        name = path.name
        pid = _TEMP_PID.match(name)
        try:
            if pid is not None:
                stale = int(pid.group(1)) != os.getpid() and not _alive(int(pid.group(1)))
            elif _TEMP.match(name):
                stale = now - path.lstat().st_mtime > min_age_s
            else:
                continue
            if stale and path.is_file():
                path.unlink()
                removed.append(path)
        except OSError:
            continue
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_CAUSES = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOENT: "the folder does not exist",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EEXIST: "a file is in the way of a folder",
}


def describe_os_error(exc: BaseException, path: Path | str | None = None) -> str | None:
    """``"cannot write <path>: the disk is full (...)"`` for an error of the machine, or None.

    Args:
        exc: the exception (an :class:`OSError`, or torch's ``RuntimeError`` from a failed
            write, which wraps the OS error in text).
        path: the path written, when the exception does not carry it.
    """
    if isinstance(exc, StorageError):
        return exc.message
    if isinstance(exc, OSError) and exc.errno in _CAUSES:
        where = exc.filename if exc.filename is not None else path
        return (f"cannot write {where}: {_CAUSES[exc.errno]} ({os.strerror(exc.errno)}); "
                f"free space, fix the folder's permissions or set REPLICATION_DATA to a "
                f"writable folder, then run the command again (finished work is kept)")
    text = str(exc)
    # torch's writer hides the OS error ("[enforce fail at inline_container.cc] unexpected
    # pos", "iostream error", "file write failed"): ask the file system itself
    torch_write = any(w in text for w in ("enforce fail", "iostream error",
                                          "file write failed", "PytorchStreamWriter"))
    if "No space left on device" in text or (torch_write and path is not None
                                             and _nearly_full(Path(path).parent)):
        return (f"cannot write {path}: the disk is full (No space left on device); free "
                f"space, then run the command again (finished work is kept)")
    return None


def _nearly_full(folder: Path, margin: int = 1 << 20) -> bool:
    """Whether the file system of ``folder`` has less than ``margin`` bytes free."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < margin


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
