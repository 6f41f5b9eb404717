"""The canvas every figure draws on: a :class:`matplotlib.figure.Figure` rendered by the Agg
canvas (no pyplot, no global backend state), saved as a PNG without creation metadata, so the
same data gives the same file."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

_DPI = 150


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
    fig.savefig(path, dpi=_DPI, metadata={"Software": None})
    return path
