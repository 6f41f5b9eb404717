"""Caches that repair themselves, and SUMO's own messages in every start failure.

- Scenario folders (``data/scenarios/<variant>-<hash>/``) hold ``hashes.json``, the SHA-256
  of every generated file. :func:`scenario_ok` checks a folder before it is used; a folder
  with a missing, changed or unreadable file is rebuilt by
  :func:`replication.sim.scenario.build_scenario` (its warm-up states are kept: they are checked
  on their own). A folder from before ``hashes.json`` is adopted when its files parse and its
  ``scenario.json`` is the requested config.
- Warm-up states (``warmup/state-seed<k>.xml.gz``) have a ``.sha256`` beside them, written
  before the state itself; :func:`warmup_ok` checks a state once per process and file
  version, and a bad one is deleted and simulated again. A state without its ``.sha256``
  (older caches, or a kill between the two writes) is adopted when it decompresses in full.
- :func:`sumo_messages` captures what SUMO writes to the process's standard error (libsumo's
  exception only says "Process Error"), so a failed start can say what SUMO said.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Iterator
from pathlib import Path

from replication.io import atomic_write_text, sha256_file

__all__ = ["SCENARIO_FILES", "scenario_ok", "record_scenario", "warmup_sidecar",
           "write_warmup_hash", "warmup_ok", "sumo_messages", "sumo_error_text"]

SCENARIO_FILES = ("road.nod.xml", "road.edg.xml", "road.rou.xml", "road.net.xml",
                  "road.sumocfg", "scenario.json")
"""The generated files of a scenario folder."""

_HASHES = "hashes.json"


_sha256 = sha256_file


def record_scenario(folder: Path) -> None:
    """Write ``hashes.json`` of a scenario folder's generated files."""
    folder = Path(folder)
    atomic_write_text(folder / _HASHES, json.dumps(
        {name: _sha256(folder / name) for name in SCENARIO_FILES}, indent=2, sort_keys=True))


def scenario_ok(folder: Path, config_json: str) -> bool:
    """Whether a scenario folder is complete, undamaged and of this config (``to_json``)."""
    folder = Path(folder)
    if not all((folder / name).is_file() for name in SCENARIO_FILES):
        return False
    try:
        if (folder / "scenario.json").read_text() != config_json:
            return False
        hashes_path = folder / _HASHES
        if hashes_path.exists():
            hashes = json.loads(hashes_path.read_text())
            return isinstance(hashes, dict) and all(
                hashes.get(name) == _sha256(folder / name) for name in SCENARIO_FILES)
        for name in SCENARIO_FILES:  # legacy folder: adopt it if every file parses
            if name.endswith((".xml", ".sumocfg")):
                ET.parse(folder / name)
    except (OSError, ValueError, ET.ParseError, UnicodeDecodeError):
        return False
    record_scenario(folder)
    return True


_VERIFIED: set[tuple[str, int, int]] = set()


def _key(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size)


def warmup_sidecar(path: Path) -> Path:
    """The ``.sha256`` file beside warm-up state ``path``."""
    return path.with_name(path.name + ".sha256")


def write_warmup_hash(tmp: Path, final: Path) -> None:
    """Record the hash of the state written at ``tmp`` that is about to become ``final``."""
    atomic_write_text(warmup_sidecar(final), _sha256(tmp) + "\n")


def warmup_ok(path: Path) -> bool:
    """Whether warm-up state ``path`` is intact (checked once per process and file version).

    A damaged state (or one whose ``.sha256`` disagrees) is deleted with its ``.sha256``,
    so that the caller simulates it again.
    """
    path = Path(path)
    if not path.is_file():
        return False
    key = _key(path)
    if key in _VERIFIED:
        return True
    side = warmup_sidecar(path)
    ok = False
    try:
        if side.exists():
            ok = side.read_text().strip() == _sha256(path)
        else:
            with gzip.open(path, "rb") as f:  # decompress in full: the CRC is checked at EOF
                while f.read(1 << 20):
                    pass
            ok = True
            atomic_write_text(side, _sha256(path) + "\n")
    except (OSError, EOFError, zlib.error, ValueError):
        ok = False
    if ok:
        _VERIFIED.add(key)
        return True
    path.unlink(missing_ok=True)
    side.unlink(missing_ok=True)
    return False


@contextlib.contextmanager
def sumo_messages() -> Iterator[dict[str, str]]:
    """Capture the process's file descriptor 2 (where SUMO's C++ code writes its errors).

    Yields a dict whose ``"text"`` holds the captured output after the block; the output is
    written on to the real standard error, so nothing is lost.
    """
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # pragma: no cover - no fd 2 (some embedded interpreters)
        yield {"text": ""}
        return
    box = {"text": ""}
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield box
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            box["text"] = tmp.read().decode(errors="replace")
            if box["text"]:
                sys.stderr.write(box["text"])
                sys.stderr.flush()


def sumo_error_text(text: str) -> str:
    """SUMO's messages in one line (``Error: ... In file '...' ...``), or ``""``."""
    return " ".join(text.split())
