"""Every result table and figure by name: where it lives, which notebook writes it.

The notebooks, the experiments that write the tables, the report that reads them and the
tests all go through :class:`Artifacts`, so a file name is written in one place only; a table
that is missing is an error that names it and the notebook that writes it, never a silently
empty report row. Every table written (:meth:`Artifacts.write`) is recorded with its SHA-256
in the results folder's ``manifest.json`` and read only through it (:meth:`Artifacts.read`):
an edited, truncated or damaged table is an :class:`replication.io.ArtifactError` naming it
and the notebook that writes it again (issue 33).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

__all__ = ["Artifact", "TABLES", "FIGURES", "Artifacts", "MissingArtifact", "seal_tables",
           "table_notebook"]


@dataclass(frozen=True)
class Artifact:
    """One result file.

    Attributes:
        file: its file name (``{algo}`` is filled in for per-algorithm tables).
        notebook: the notebook that writes it.
        what: one line on its content.
    """

    file: str
    notebook: str
    what: str


_PREDICTORS_NB = "02_model_validation (src krauss) or 04_evaluation (src policy)"
"""Who writes the predictor tables of each source."""

TABLES: dict[str, Artifact] = {
    "capacity_drop": Artifact("capacity_drop.csv", "01_scenario",
                              "per road: the flow before breakdown C, the queue discharge q_d "
                              "and the capacity drop (issue 35)"),
    "breakdown": Artifact("breakdown.csv", "01_scenario",
                          "per road and demand: the probability of breakdown (issue 35)"),
    "table1_krauss": Artifact("table1_krauss.csv", "02_model_validation",
                              "Table 1 on the Krauss-driven platoon"),
    "errors_krauss": Artifact("errors_krauss.csv", "02_model_validation",
                              "one-step prediction errors per step and cell (Fig. 3)"),
    "training_summary": Artifact("training_summary.csv", "03_training",
                                 "per run: timeout-free step, early and final rewards"),
    "curves": Artifact("curves_{algo}.csv", "03_training",
                       "learning curve over seeds of one algorithm (Fig. 4)"),
    "evaluation_episodes": Artifact("evaluation_episodes.csv", "04_evaluation",
                                    "one row per controller and held-out state, every measure"),
    "evaluation_summary": Artifact("evaluation_summary.csv", "04_evaluation",
                                   "per method: means, spreads, paired intervals vs Krauss"),
    "evaluation_summary_trainstates": Artifact(
        "evaluation_summary_trainstates.csv", "04_evaluation",
        "the evaluation summary on the training warm-up states (A13)"),
    "fuel_rate": Artifact("fuel_rate.csv", "04_evaluation",
                          "mean fuel rate per step and method (Fig. 5)"),
    "density_mean": Artifact("density_mean.csv", "04_evaluation",
                             "mean density per window step, cell and method (Fig. 6)"),
    "network_sweep": Artifact("network_sweep.csv", "04_evaluation",
                              "the road's measures per demand and method, vs Krauss"),
    "network_sweep_episodes": Artifact("network_sweep_episodes.csv", "04_evaluation",
                                       "one row per demand, controller and state"),
    "network_windows": Artifact("network_windows.csv", "04_evaluation",
                                "the road at 600/900/1200 s and the fixed trip set, vs Krauss "
                                "(issue 21)"),
    "network_windows_episodes": Artifact("network_windows_episodes.csv", "04_evaluation",
                                         "one row per controller and held-out state: the road "
                                         "at every window and the trip set (issue 21)"),
    "table1_policy": Artifact("table1_policy.csv", "04_evaluation",
                              "Table 1 on the Dyna-Q policies' episodes"),
    "errors_policy": Artifact("errors_policy.csv", "04_evaluation",
                              "one-step prediction errors on the Dyna-Q policies' episodes"),
    # the model against persistence, on the Krauss episodes (src=krauss, notebook 02) or the
    # Dyna-Q policies' evaluation episodes (src=policy, notebook 04: after the training, so the
    # first run writes what every later run writes, issue 33)
    "table1_persistence": Artifact("table1_persistence_{src}.csv", _PREDICTORS_NB,
                                   "Table 1 with the persistence predictor"),
    "errors_persistence": Artifact("errors_persistence_{src}.csv", _PREDICTORS_NB,
                                   "one-step errors of the persistence predictor"),
    "fig3_summary": Artifact("fig3_summary_{src}.csv", _PREDICTORS_NB,
                             "Fig. 3's curves summarised, with and without the first step"),
    "predictors": Artifact("predictors_{src}.csv", _PREDICTORS_NB,
                           "model and persistence errors by horizon, pooled"),
    "predictors_multistep": Artifact("predictors_multistep_{src}.csv", _PREDICTORS_NB,
                                     "model and persistence errors by horizon and episode"),
}
"""The result tables of ``data/results/<profile>/``."""

FIGURES: dict[str, Artifact] = {
    "road": Artifact("fig2_road.png", "01_scenario", "the road (Fig. 2)"),
    "capacity": Artifact("capacity.png", "01_scenario", "discharge against demand"),
    "capacity_drop": Artifact("capacity_drop.png", "01_scenario",
                              "each road's flow before breakdown, queue discharge and "
                              "probability of breakdown against demand (issue 35)"),
    "krauss_density": Artifact("fig6a_krauss_density.png", "01_scenario",
                               "density of one Krauss episode"),
    "speed_error": Artifact("fig3_speed_error.png", "02_model_validation",
                            "speed prediction error over time (Fig. 3)"),
    "multistep": Artifact("multistep_error.png", "02_model_validation",
                          "open-loop prediction errors by horizon"),
    "speed_error_predictors": Artifact("fig3_speed_error_predictors.png", "02_model_validation",
                                       "Fig. 3 with persistence, and without the first step"),
    "multistep_predictors": Artifact("multistep_predictors.png", "02_model_validation",
                                     "model against persistence by horizon"),
    "learning_curves": Artifact("fig4_learning_curves.png", "03_training",
                                "training reward curves (Fig. 4)"),
    "fuel_rate": Artifact("fig5_fuel_rate.png", "04_evaluation", "fuel rate over time (Fig. 5)"),
    "density": Artifact("fig6_density.png", "04_evaluation", "density heat maps (Fig. 6)"),
    "trajectories": Artifact("fig_trajectories.png", "04_evaluation",
                             "the platoon's trajectory over the density, three controllers"),
    "network_sweep": Artifact("fig_network_sweep.png", "04_evaluation",
                              "total time spent vs Krauss at every demand"),
    "forest": Artifact("fig_forest.png", "06_report",
                       "every controller's change against Krauss, with intervals"),
    "fuel_decomposition": Artifact("fig_fuel_decomposition.png", "06_report",
                                   "episode fuel difference: length against rate"),
    "limit_bracket": Artifact("fig_limit_bracket.png", "06_report",
                              "the road's limit from both sides: the searches' convergence, "
                              "the best found and the bound (issue 35)"),
    "limit": Artifact("fig_limit.png", "06_report",
                      "the road's limit: searched plans, fixed rules and policies vs Krauss "
                      "(paper profile)"),
    "limit_map": Artifact("fig_limit_map.png", "06_report",
                          "where one platoon can help: the bracket over demand, per road "
                          "(issue 35, paper profile)"),
}
"""The figures of ``figures/`` (``figures/<profile key>/`` for any profile but ``paper``)."""


class MissingArtifact(FileNotFoundError):
    """A result table that should exist does not; the message names it and its notebook."""


def table_notebook(file: str) -> str:
    """The notebook that writes the table file ``file`` (``predictors_policy.csv``: 04)."""
    for art in TABLES.values():
        pattern = art.file.replace("{algo}", "*").replace("{src}", "*")
        if Path(file).match(pattern):
            if "{src}" in art.file:
                return "04_evaluation" if file.endswith("_policy.csv") else "02_model_validation"
            return art.notebook
    return "06_report"


def _tables_fix(results: Path, file: str | None = None) -> str:
    from replication.io import shown_path

    shown = shown_path(results)
    nb = table_notebook(file) if file else "the notebook that writes it"
    restore = (f"restore it (git checkout -- {shown}) or " if not Path(shown).is_absolute()
               else "")
    named = Path(results).name in ("quick", "short", "paper")
    profile = Path(results).name if named else "<its profile> --set ... (profile.json there)"
    return (f"{restore}write it again: python -m replication reproduce --profile {profile} "
            f"--only {nb[:2]} (notebook {nb}; finished runs and recordings are reused)")


def _record(results: Path, names: list[str]) -> None:
    """Record ``names`` (files of ``results``) with their hashes in its ``manifest.json``,
    keeping the other entries when the manifest is readable (a damaged one is replaced: the
    tables it vouched for are then refused until written again)."""
    from replication.io import ArtifactError, atomic_write_json, read_manifest, sha256_file

    path = results / "manifest.json"
    try:
        old = read_manifest(path, "")
    except ArtifactError:
        old = None
    files = dict(old.get("files", {})) if isinstance(old, dict) and isinstance(
        old.get("files"), dict) else {}
    files.update({n: sha256_file(results / n) for n in names})
    atomic_write_json(path, {"version": 1, "files": dict(sorted(files.items()))})


def seal_tables(results: Path) -> list[str]:
    """Record every table of :data:`TABLES` present in ``results`` in its ``manifest.json``
    as it is (how the committed results folders got theirs; :meth:`Artifacts.write` records
    each table it writes); returns the names recorded."""
    results = Path(results)
    names = sorted({p.name for art in TABLES.values()
                    for p in results.glob(art.file.replace("{algo}", "*").replace("{src}", "*"))
                    if p.is_file()})
    if names:
        _record(results, names)
    return names


@dataclass(frozen=True)
class Artifacts:
    """The result tables and figures of one profile.

    Attributes:
        results: the folder of the tables (``data/results/<profile key>/``).
        figures: the folder of the figures.
        figure_link: the figures' folder as the report links it (``figures`` or
            ``figures/<profile key>``).
    """

    results: Path
    figures: Path
    figure_link: str = "figures"

    @classmethod
    def of(cls, key: str, results: Path | None = None) -> Artifacts:
        """The artifacts of the profile with key ``key`` (``paper``, ``short-4a57b15a``);
        ``results`` overrides the tables' folder (a copy elsewhere, a test's folder)."""
        from replication.sim.scenario import data_dir, figures_dir

        link = "figures" if key == "paper" else f"figures/{key}"
        figs = figures_dir() if key == "paper" else figures_dir() / key
        return cls(results=Path(results) if results is not None
                   else data_dir() / "results" / key, figures=figs, figure_link=link)

    # -- tables ---------------------------------------------------------------------------
    def table(self, name: str, **fmt: str) -> Path:
        """Path of table ``name`` (a key of :data:`TABLES`; ``algo=`` for ``curves``)."""
        if name not in TABLES:
            raise KeyError(f"unknown table {name!r}; known: {', '.join(TABLES)}")
        return self.results / TABLES[name].file.format(**fmt)

    def has(self, name: str, **fmt: str) -> bool:
        """Whether table ``name`` exists."""
        return self.table(name, **fmt).exists()

    def read(self, name: str, **fmt: str) -> pd.DataFrame:
        """Table ``name`` as a DataFrame, read once through the folder's ``manifest.json``.

        Raises:
            MissingArtifact: the file does not exist (the message names the notebook).
            replication.io.ArtifactError: the manifest is missing or damaged, does not list
                the table, or the table differs from its hash (naming it and the notebook
                that writes it again).
        """
        import io

        from replication.io import ArtifactError, manifest_files, read_verified

        path = self.table(name, **fmt)
        if not path.exists():
            raise MissingArtifact(f"result table {path} ({TABLES[name].what}) is missing: run "
                                  f"notebook {table_notebook(path.name)} of this profile "
                                  f"first")
        fix = _tables_fix(self.results, path.name)
        digest = manifest_files(self.results / "manifest.json", fix,
                                required=(path.name,))[path.name]
        try:
            return pd.read_csv(io.BytesIO(read_verified(path, digest, fix)))
        except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
            raise ArtifactError(f"{path} is damaged ({exc}); {fix}") from None

    def write(self, name: str, df: pd.DataFrame, **fmt: str) -> Path:
        """Write table ``name`` atomically and record its hash in the folder's
        ``manifest.json`` (through which :meth:`read` reads it)."""
        from replication.io import atomic_to_csv

        path = atomic_to_csv(df, self.table(name, **fmt))
        _record(self.results, [path.name])
        return path

    def json(self, file: str, default: Any = None) -> Any:
        """A JSON file of the results folder (``profile.json``, ``provenance.json``, ...), or
        ``default`` if it does not exist."""
        path = self.results / file
        return json.loads(path.read_text()) if path.exists() else default

    # -- figures --------------------------------------------------------------------------
    def figure(self, name: str) -> Path:
        """Path of figure ``name`` (a key of :data:`FIGURES`); its folder is created."""
        self.figures.mkdir(parents=True, exist_ok=True)
        return self.figures / FIGURES[name].file

    @property
    def studies(self) -> Path:
        """The training studies' folders, ``data/results/studies/`` (beside the profiles')."""
        return self.results.parent / "studies"

    def figure_ref(self, name: str) -> str:
        """The figure as the report links it (``figures/fig3_speed_error.png``)."""
        return f"{self.figure_link}/{FIGURES[name].file}"
