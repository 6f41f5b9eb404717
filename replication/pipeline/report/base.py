"""What every row of the report is made of: the paper's numbers, the row type, the context
that reads a profile's result tables, and the closed vocabulary of the claims' verdicts.

Every family of rows (:mod:`replication.pipeline.report.model`, ``learning``, ``fuel``,
``road``, ``behaviour``, ``studies``) and the rendering build on this module; it imports
nothing else of the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import pandas as pd

from replication.io import read_paper_numbers, repo_root
from replication.pipeline.artifacts import Artifacts
from replication.profiles import Profile


@cache
def paper_numbers() -> dict[str, dict[str, Any]]:
    """The paper's numbers by id (``data/paper/numbers.json``, part of the repository, read
    through its manifest: :func:`replication.io.read_paper_numbers`)."""
    return read_paper_numbers()


def _paper(qid: str) -> str:
    return paper_numbers()[qid]["paper"]


def _value(qid: str, key: str) -> float:
    return float(paper_numbers()[qid]["values"][key])


@dataclass(frozen=True)
class Row:
    """One row of the report.

    Attributes:
        id: the number's id (``T1-density``, ``R-fuel``, ...).
        paper: the paper's value as the report shows it.
        ours: this run's value, with its spread or interval.
        verdict: ``agree``, ``differ ...``, ``see A3`` ...
        rule: how the verdict follows from the numbers.
        rests_on: the assumptions it depends on.
        figure: the figure's link, if any.
        why_key: which interpretation of its family's ``WHY`` applies (default: by the verdict).
        why: a measured interpretation, used instead of the family's ``WHY`` when given.
        headline: the table's short "ours": the headline number with its interval (empty:
            ``ours`` clipped at a clause, :func:`clip`).
        short: the findings table's short verdict (empty: ``verdict`` clipped).
    """

    id: str
    paper: str
    ours: str
    verdict: str
    rule: str
    rests_on: str
    figure: str = ""
    why_key: str = ""
    why: str = ""
    headline: str = ""
    short: str = ""


@dataclass
class Context:
    """What a row function reads: the profile and its result tables (each read once).

    Attributes:
        profile: the profile the results come from.
        art: where its tables and figures are.
        tables: tables already read (or given, in tests), by name.
        standing: the studies' standing tables by study, once read (:func:`study_standing`).
        link_base: the folder of the report being written: figure links are relative to it
            (None: the repository's root).
    """

    profile: Profile
    art: Artifacts
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    standing: dict[str, pd.DataFrame] | None = None
    link_base: Path | None = None

    def read(self, name: str, **fmt: str) -> pd.DataFrame:
        """Table ``name`` (raises :class:`MissingArtifact` naming it if it does not exist)."""
        key = name + "".join(f":{v}" for v in fmt.values())
        if key not in self.tables:
            self.tables[key] = self.art.read(name, **fmt)
        return self.tables[key]

    def has(self, name: str) -> bool:
        """Whether table ``name`` exists (or was given)."""
        return name in self.tables or self.art.has(name)

    def method(self, name: str, method: str) -> dict[str, Any] | None:
        """The row of ``method`` in summary table ``name``, as a dict (None if absent)."""
        rows = self.read(name)
        rows = rows[rows["method"] == method]
        return None if rows.empty else rows.iloc[0].to_dict()

    def figure(self, name: str) -> str:
        """The link of figure ``name`` (a key of :data:`FIGURES` or ``study_<study>``),
        relative to :attr:`link_base`."""
        from replication.pipeline.artifacts import FIGURES

        file = FIGURES[name].file if name in FIGURES else f"{name}.png"
        return self.link(self.art.figures / file)

    def link(self, path: Path) -> str:
        """``path`` as a link from the report's folder (POSIX separators)."""
        import os

        base = self.link_base if self.link_base is not None else repo_root()
        return Path(os.path.relpath(Path(path).resolve(), Path(base).resolve())).as_posix()

    @property
    def literal(self) -> bool:
        """Whether the profile runs the literal (``paper``) variant."""
        return dict(self.profile.env).get("variant", self.profile.variant) == "paper"

    @property
    def algos(self) -> tuple[str, ...]:
        """The trained algorithms."""
        return self.profile.algos


NOT_DECIDED = "not decided at this sample"
"""The verdict of a row whose sample is too small for its rule (:func:`not_decided`)."""


def not_decided(n: str) -> str:
    """``not decided at this sample (n = 2 held-out states)``."""
    return f"{NOT_DECIDED} (n = {n})"


VERDICTS = ("agree", "differ", "not testable")
"""The closed vocabulary of the claims table."""


def verdict_class(verdict: str) -> str:
    """A claim's verdict in the closed vocabulary :data:`VERDICTS`: ``agree ...`` is
    agree, ``differ ...`` differ, ``not ...`` (not run, not testable) not testable.

    Raises:
        ValueError: a verdict outside the vocabulary (a row that must say which it is).
    """
    for prefix, cls in (("agree", "agree"), ("differ", "differ"), ("not ", "not testable")):
        if verdict.startswith(prefix):
            return cls
    raise ValueError(f"verdict {verdict!r} is not one of {', '.join(VERDICTS)} (or a "
                     f"qualified form of one)")
