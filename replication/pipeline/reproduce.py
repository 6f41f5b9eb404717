"""One-command reproduction: run the numbered notebooks in order, headless, with papermill."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from replication.config import ConfigError
from replication.io import atomic_write_json, repo_root
from replication.profiles import Profile, get_profile
from replication.sim.scenario import data_dir

__all__ = ["notebooks_dir", "list_notebooks", "reproduce", "resolve_data_paths",
           "NotebookFailed", "where_things_went", "write_index", "relative_paths"]


class NotebookFailed(RuntimeError):
    """A notebook failed; the message names the notebook and the cell."""


def notebooks_dir() -> Path:
    """The repository's ``notebooks/`` folder."""
    return repo_root() / "notebooks"


def resolve_data_paths() -> None:
    """Make relative ``REPLICATION_DATA`` / ``REPLICATION_FIGURES`` absolute, once.

    The notebooks run with their own folder as working directory, so a relative path would
    name another folder there; resolved against the caller's directory before they start,
    every notebook and worker process sees the same folders.
    """
    for var in ("REPLICATION_DATA", "REPLICATION_FIGURES"):
        value = os.environ.get(var)
        if value and not os.path.isabs(value):
            os.environ[var] = str(Path(value).resolve())


def list_notebooks(folder: Path | None = None) -> list[Path]:
    """The numbered notebooks ``NN_name.ipynb`` in order."""
    folder = folder or notebooks_dir()
    return sorted(p for p in folder.glob("[0-9][0-9]_*.ipynb"))


def _checked_notebooks(folder: Path | None, only: list[str] | None, n_workers: int,
                       backend: str) -> list[Path]:
    """The notebooks, once the arguments that do not go into the profile are checked."""
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ConfigError(f"n_workers must be an integer >= 1, got {n_workers!r}")
    if backend not in ("process", "ray"):
        raise ConfigError(f"backend must be 'process' or 'ray', got {backend!r}")
    notebooks = list_notebooks(folder)
    if only:
        unmatched = [o for o in only if not any(nb.name.startswith(o) for nb in notebooks)]
        if unmatched:
            raise ConfigError(f"--only {', '.join(map(repr, unmatched))} matches no notebook; "
                              f"the notebooks are {', '.join(nb.name for nb in notebooks)}")
    return notebooks


def _notebook_params(name: str, p: Profile, profile: str, timings: dict[str, float],
                     env_overrides: dict[str, object] | None,
                     agent_overrides: dict[str, object] | None, n_workers: int, backend: str,
                     ray_address: str | None) -> dict[str, object]:
    """The papermill parameters of notebook ``name`` under profile ``p``."""
    params: dict[str, object] = {"profile": profile}
    if p.custom:
        params.update(env_overrides=dict(env_overrides or {}),
                      agent_overrides=dict(agent_overrides or {}))
    if name.startswith("03"):
        params.update(n_workers=n_workers, backend=backend, ray_address=ray_address)
    if name.startswith("06"):
        # the notebooks' last recorded durations: a rerun of only some still adds up
        params["wall_time_s"] = float(sum(v for k, v in timings.items() if k != name))
        if p.name == "paper" and not p.custom:  # the committed report: the full budget
            # relative to the notebooks' folder (their working directory): no machine path
            params["report_out"] = os.path.relpath(repo_root() / "REPORT.md", notebooks_dir())
    return params


def reproduce(profile: str = "quick", only: list[str] | None = None,
              out_dir: Path | None = None, kernel: str = "python3", n_workers: int = 1,
              backend: str = "process", ray_address: str | None = None,
              folder: Path | None = None, env_overrides: dict[str, object] | None = None,
              agent_overrides: dict[str, object] | None = None) -> list[Path]:
    """Execute every numbered notebook with ``profile`` as its parameter.

    Args:
        profile: ``quick`` or ``paper``.
        only: run only notebooks whose name starts with one of these prefixes (``["01"]``).
        out_dir: where executed notebooks go (default ``notebooks/executed/<profile>``).
        kernel: Jupyter kernel name.
        n_workers: parallel training processes (notebook 03).
        backend: ``process`` (this machine) or ``ray`` (a Ray cluster) for training.
        ray_address: the Ray cluster's address (``None``: a local Ray instance).
        folder: where the notebooks are (default ``notebooks/``).
        env_overrides: environment fields every notebook applies on top of the profile
            (``{"inflow": 3300}``): a study of another demand, bottleneck or reward.
        agent_overrides: AgentConfig fields for the training runs.

    Returns:
        Paths of the executed notebooks.

    Raises:
        NotebookFailed: naming the notebook and the failing cell.
    """
    import papermill as pm

    p = get_profile(profile, env_overrides, agent_overrides)  # validate before anything runs
    notebooks = _checked_notebooks(folder, only, n_workers, backend)
    resolve_data_paths()
    from replication.agents.numerics import scope_note

    print(f"[reproduce] {scope_note()}", flush=True)
    out_dir = out_dir or notebooks_dir() / "executed" / p.key
    out_dir.mkdir(parents=True, exist_ok=True)
    timings_path = data_dir() / "results" / p.key / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    timings = {k: v for k, v in timings.items() if k in {nb.name for nb in notebooks}}
    from replication.pipeline import floor

    before, started = floor.recorded(), time.time()  # the floor counts what this run simulates
    done = []
    for nb in notebooks:
        if only and not any(nb.name.startswith(prefix) for prefix in only):
            continue
        out = out_dir / nb.name
        t0 = time.time()
        print(f"[reproduce] {nb.name} (profile {profile}) ...", flush=True)
        params = _notebook_params(nb.name, p, profile, timings, env_overrides,
                                  agent_overrides, n_workers, backend, ray_address)
        try:
            pm.execute_notebook(str(nb), str(out), parameters=params,
                                kernel_name=kernel, cwd=str(nb.parent), progress_bar=False)
        except pm.PapermillExecutionError as exc:
            evalue = " ".join(str(exc.evalue).split())  # one line
            raise NotebookFailed(f"notebook {nb.name} failed in cell {exc.exec_count} "
                                 f"(index {exc.cell_index}): {exc.ename}: {evalue}; "
                                 f"executed copy: {out}") from exc
        relative_paths(out)
        timings[nb.name] = time.time() - t0
        atomic_write_json(timings_path, timings)
        print(f"[reproduce] {nb.name} done in {timings[nb.name]:.0f} s", flush=True)
        done.append(out)
    index = write_index(data_dir() / "results")
    for line in where_things_went(p, out_dir, index):
        print(f"[reproduce] {line}", flush=True)
    print(f"[reproduce] {_floor_line(p, before, time.time() - started)}", flush=True)
    return done


def _floor_line(p: Profile, before: frozenset[str], wall_s: float) -> str:
    """The run's wall time against its floor (:mod:`replication.pipeline.floor`); a failure
    to measure the floor is named, never the run's failure."""
    from replication.pipeline import floor

    try:
        return floor.floor_line(wall_s, floor.measure_floor(p, before))
    except Exception as exc:  # noqa: BLE001 - the run itself is done
        return f"wall time {wall_s / 60:.1f} min; floor not measured: {exc}"


def relative_paths(notebook: Path, root: Path | None = None) -> Path:
    """Rewrite the executed ``notebook`` without this machine's paths: every occurrence of the
    repository's root (papermill's ``input_path`` / ``output_path``, parameters, printed
    paths) becomes relative to it, and the Python installation's prefix becomes
    ``<python>``; the notebook stays valid JSON (the paths are replaced inside its strings).

    Returns:
        ``notebook``.
    """
    import sys

    root = Path(root) if root is not None else repo_root()
    text = Path(notebook).read_text()
    new = text
    for prefix, to in ((str(root.resolve()) + os.sep, ""), (str(root) + os.sep, ""),
                       (sys.prefix + os.sep, "<python>/"),
                       (sys.base_prefix + os.sep, "<python>/")):
        new = new.replace(json.dumps(prefix)[1:-1], json.dumps(to)[1:-1])
    if new != text:
        from replication.io import atomic_write_text

        atomic_write_text(Path(notebook), new)
    return Path(notebook)


def where_things_went(p: Profile, executed: Path, index: Path | None = None) -> list[str]:
    """The lines ``reproduce`` ends with: the report, the tables, the figures and the
    executed notebooks of profile ``p`` (and, for a study with overrides, its overrides)."""
    from replication.pipeline.artifacts import Artifacts
    from replication.pipeline.report import user_overrides

    art = Artifacts.of(p.key)
    lines = []
    if p.custom:
        lines.append(f"overrides: {user_overrides(p)}")
        parent = Artifacts.of(get_profile(p.name).key).results / "report.md"
        if parent.exists():
            lines.append(f"listed under \"Under other choices\" in: {parent}")
    if p.name == "paper" and not p.custom:
        lines.append(f"report: {repo_root() / 'REPORT.md'} (and {art.results / 'report.md'})")
    else:
        lines.append(f"report: {art.results / 'report.md'}")
    lines += [f"tables: {art.results}", f"figures: {art.figures}",
              f"executed notebooks: {executed}"]
    if index is not None:
        lines.append(f"every profile's and study's results: {index}")
    return lines


def write_index(results: Path) -> Path | None:
    """Write ``<results>/index.md``: one line per results folder that has a ``profile.json``
    (the profiles and every ``<profile>-<hash>`` study): its key, overrides, the date of its
    report and the report's link. None if there is no such folder."""
    from replication.pipeline.report import user_overrides

    rows = []
    for folder in sorted(results.iterdir()) if results.exists() else []:
        desc_path = folder / "profile.json"
        if not desc_path.exists():
            continue
        desc = json.loads(desc_path.read_text())
        prov_path = folder / "provenance.json"
        prov = json.loads(prov_path.read_text()) if prov_path.exists() else {}
        over = user_overrides(desc)
        report = (f"[report.md]({folder.name}/report.md)" if (folder / "report.md").exists()
                  else "not written yet")
        rows.append(f"| {folder.name} | {desc.get('name', 'not recorded')} | "
                    f"{over or '(none)'} | {prov.get('date', 'no report yet')} | {report} |")
    if not rows:
        return None
    text = "\n".join(["# Results folders", "",
                       "Written by `python -m replication reproduce` after every run: one line "
                       "per profile and per study with overrides (`--set`, `--agent`).", "",
                       "| folder | profile | overrides | report date | report |",
                       "|---|---|---|---|---|", *rows]) + "\n"
    from replication.io import atomic_write_text

    return atomic_write_text(results / "index.md", text)
