"""The canvas every figure draws on: a :class:`matplotlib.figure.Figure` rendered by the Agg
canvas (no pyplot, no global backend state), saved as a PNG without creation metadata, so the
same data gives the same file. Every PNG carries its axis labels and titles as the text chunk
``Labels`` (:data:`LABELS_KEY`, a JSON list), so a test reads what every figure's axes say
(tests/test_signs.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

_DPI = 150

LABELS_KEY = "Labels"
"""The PNG text chunk holding a figure's axis labels and titles (:func:`figure_labels`)."""


def figure_labels(fig: Figure) -> list[str]:
    """Every non-empty axis label and title of ``fig`` (each axes' x label, y label and
    title, and the figure's suptitle, supxlabel and supylabel), in drawing order."""
    out = []
    for ax in fig.axes:
        out += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()]
    for attr in ("_suptitle", "_supxlabel", "_supylabel"):
        text = getattr(fig, attr, None)
        if text is not None:
            out.append(text.get_text())
    return [t for t in out if t]


def read_figure_labels(path: str | Path) -> list[str] | None:
    """The labels :func:`_save` wrote into the PNG ``path``; None if it carries none."""
    from PIL import Image

    with Image.open(path) as im:
        text = im.info.get(LABELS_KEY)
    return None if text is None else list(json.loads(text))


def _read(data: pd.DataFrame | str | Path) -> pd.DataFrame:
    return data if isinstance(data, pd.DataFrame) else pd.read_csv(data)


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # no creation metadata, so the same data gives the same file
    fig.savefig(path, dpi=_DPI, metadata={"Software": None,
                                          LABELS_KEY: json.dumps(figure_labels(fig))})
    return path
