"""Refresh the outputs nbval checks: run every notebook on the quick profile, keep outputs.

Runs each numbered notebook with papermill (headless, the ``python3`` kernel, default
parameters, data and figures in a temporary folder) and writes it back in place, keeping
only the outputs of cells marked ``# NBVAL_CHECK_OUTPUT``: those are what
``pytest --nbval-lax`` compares on every test run (same seed, same output). Usage:
``.venv/bin/python scripts/store_notebook_outputs.py``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import nbformat
import papermill as pm

from replication.pipeline.reproduce import list_notebooks

MARK = "# NBVAL_CHECK_OUTPUT"


def main(argv: list[str] | None = None) -> None:
    if argv:
        from replication.config import ConfigError

        raise ConfigError(f"store_notebook_outputs.py takes no arguments, got {argv}")
    tmp = Path(tempfile.mkdtemp(prefix="nbval-refresh-"))
    os.environ["REPLICATION_DATA"] = str(tmp / "data")
    os.environ["REPLICATION_FIGURES"] = str(tmp / "figures")
    for path in list_notebooks():
        out = tmp / path.name
        pm.execute_notebook(str(path), str(out), kernel_name="python3", cwd=str(path.parent),
                            progress_bar=False)
        nb = nbformat.read(out, as_version=4)
        for cell in nb.cells:
            cell.metadata.pop("papermill", None)
            cell.metadata.pop("execution", None)
            if cell.cell_type != "code":
                continue
            if not cell.source.lstrip().startswith(MARK):
                cell.outputs = []
                cell.execution_count = None
        nb.metadata.pop("papermill", None)
        nbformat.write(nb, path)
        print(f"stored {path.name}")


if __name__ == "__main__":
    from replication.__main__ import run_script

    sys.exit(run_script(main))
