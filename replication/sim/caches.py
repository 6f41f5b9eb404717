"""Caches that repair themselves, and SUMO's own messages in every start failure.

- Scenario folders (``data/scenarios/<variant>-<hash>/``) hold ``hashes.json``, the SHA-256
  of every generated file. :func:`scenario_ok` checks a folder before it is used; a folder
  whose ``hashes.json`` is missing, damaged or incomplete, or with a missing, changed or
  unreadable file, is rebuilt by :func:`replication.sim.scenario.build_scenario` (its warm-up
  states are kept: they are checked on their own). Nothing is adopted by hashing it as it is.
- Warm-up states (``warmup/state-seed<k>.xml.gz``) have a ``.sha256`` beside them, written
  before the state itself: a JSON object binding the state's SHA-256 to its SUMO seed ``k``,
  its scenario folder's name (the config's hash) and the hashes of the scenario's generated
  sources (:func:`write_warmup_hash`). The state is checked to be whole (it decompresses in
  full and its XML is complete) before it is bound. :func:`warmup_ok` checks a state once
  per process and file version; a state without its ``.sha256``, with an older one, with
  one of another seed or scenario (a state copied in with its hash file) or whose bytes
  differ is deleted and simulated again.
- :func:`sumo_messages` captures what SUMO writes to the process's standard error (libsumo's
  exception only says "Process Error"), so a failed start can say what SUMO said.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import re
import sys
import tempfile
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Iterator
from pathlib import Path

from replication.io import atomic_write_text, sha256_bytes, sha256_file

__all__ = ["SCENARIO_FILES", "scenario_ok", "record_scenario", "warmup_sidecar",
           "write_warmup_hash", "warmup_ok", "warmup_whole", "sumo_messages",
           "sumo_error_text", "WarmupStateError"]

SCENARIO_FILES = ("road.nod.xml", "road.edg.xml", "road.rou.xml", "road.net.xml",
                  "road.sumocfg", "scenario.json")
"""The generated files of a scenario folder."""

_SOURCES = tuple(n for n in SCENARIO_FILES if n != "road.net.xml")
"""The generated files that are the same on every build (netconvert stamps the network with
the time of its build): a warm-up state is bound to these."""

_HASHES = "hashes.json"
_SIDECAR_VERSION = 2


class WarmupStateError(RuntimeError):
    """A warm-up state SUMO wrote that is not whole (cut off, or not a SUMO state)."""


_sha256 = sha256_file


def record_scenario(folder: Path) -> None:
    """Write ``hashes.json`` of a scenario folder's generated files."""
    folder = Path(folder)
    atomic_write_text(folder / _HASHES, json.dumps(
        {name: _sha256(folder / name) for name in SCENARIO_FILES}, indent=2, sort_keys=True))


def _recorded_hashes(folder: Path) -> dict[str, str] | None:
    """``hashes.json`` of ``folder`` when it is a whole record of :data:`SCENARIO_FILES`."""
    try:
        hashes = json.loads((Path(folder) / _HASHES).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(hashes, dict) or not all(
            isinstance(hashes.get(n), str) for n in SCENARIO_FILES):
        return None
    return hashes


def scenario_ok(folder: Path, config_json: str) -> bool:
    """Whether a scenario folder is complete, undamaged and of this config (``to_json``).

    A folder without a whole ``hashes.json`` is not (it is rebuilt, never adopted).
    """
    folder = Path(folder)
    if not all((folder / name).is_file() for name in SCENARIO_FILES):
        return False
    hashes = _recorded_hashes(folder)
    if hashes is None:
        return False
    try:
        if (folder / "scenario.json").read_text() != config_json:
            return False
        return all(hashes[name] == _sha256(folder / name) for name in SCENARIO_FILES)
    except (OSError, UnicodeDecodeError):
        return False


_VERIFIED: set[tuple[str, int, int, int, int]] = set()
_SEED = re.compile(r"^state-seed(\d+)\.xml\.gz$")


def _key(path: Path) -> tuple[str, int, int, int, int]:
    """The state's and its ``.sha256``'s versions (a change of either is checked again)."""
    st = path.stat()
    try:
        side = warmup_sidecar(path).stat()
        side_key = (side.st_mtime_ns, side.st_size)
    except OSError:
        side_key = (-1, -1)
    return (str(path), st.st_mtime_ns, st.st_size, *side_key)


def warmup_sidecar(path: Path) -> Path:
    """The ``.sha256`` file beside warm-up state ``path``."""
    return path.with_name(path.name + ".sha256")


def _binding(state_sha: str, final: Path) -> dict[str, object] | None:
    """What a warm-up state at ``final`` is bound to: its bytes, seed and scenario."""
    final = Path(final)
    seed = _SEED.match(final.name)
    scenario = final.parent.parent
    hashes = _recorded_hashes(scenario)
    if seed is None or hashes is None:
        return None
    sources = sha256_bytes(json.dumps({n: hashes[n] for n in _SOURCES},
                                      sort_keys=True).encode())
    return {"version": _SIDECAR_VERSION, "sha256": state_sha, "seed": int(seed.group(1)),
            "scenario": scenario.name, "sources": sources}


def warmup_whole(path: Path) -> bool:
    """Whether ``path`` is a whole SUMO state: it decompresses in full (gzip's CRC is
    checked at the end) and its XML parses to the end with a ``snapshot`` root."""
    try:
        root_tag = None
        with gzip.open(path, "rb") as f:
            for event, elem in ET.iterparse(f, events=("start", "end")):
                if root_tag is None:
                    root_tag = elem.tag
                if event == "end":
                    elem.clear()
    except (OSError, EOFError, zlib.error, ET.ParseError, ValueError):
        return False
    return root_tag == "snapshot"


def write_warmup_hash(tmp: Path, final: Path) -> None:
    """Record the binding of the state written at ``tmp`` that is about to become ``final``.

    Raises:
        WarmupStateError: the state at ``tmp`` is not whole (it is not bound, so it is never
            used; the caller's atomic write removes it).
    """
    if not warmup_whole(tmp):
        raise WarmupStateError(f"SUMO wrote an incomplete warm-up state for {final} (cut "
                               f"off or not a SUMO state); it is not kept")
    binding = _binding(_sha256(tmp), final)
    if binding is None:
        raise WarmupStateError(f"{final} is not state-seed<k>.xml.gz in the warmup folder of "
                               f"a scenario folder with a whole hashes.json")
    atomic_write_text(warmup_sidecar(final), json.dumps(binding, sort_keys=True) + "\n")


def warmup_ok(path: Path) -> bool:
    """Whether warm-up state ``path`` is intact and bound to its seed and scenario (checked
    once per process and file version).

    A state that is not (no ``.sha256``, an older one, one of another seed or scenario, or
    bytes that differ) is deleted with its ``.sha256``, so that the caller simulates it
    again.
    """
    path = Path(path)
    if not path.is_file():
        warmup_sidecar(path).unlink(missing_ok=True)
        return False
    key = _key(path)
    if key in _VERIFIED:
        return True
    side = warmup_sidecar(path)
    ok = False
    try:
        recorded = json.loads(side.read_text())
        ok = (isinstance(recorded, dict) and recorded == _binding(_sha256(path), path)
              and warmup_whole(path))  # a few ms, once per process and file version
    except (OSError, ValueError, UnicodeDecodeError):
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
