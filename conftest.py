"""Test session setup (tests and notebooks): generated data and figures go to a temporary folder.

The notebooks under nbval inherit these variables, so a test run never overwrites the
committed ``data/`` and ``figures/``.
"""

from __future__ import annotations

import os
import tempfile

_TMP = tempfile.mkdtemp(prefix="replication-tests-")
os.environ.setdefault("REPLICATION_DATA", os.path.join(_TMP, "data"))
os.environ.setdefault("REPLICATION_FIGURES", os.path.join(_TMP, "figures"))
os.environ.setdefault("MPLBACKEND", "Agg")


# -- pytest-xdist (`make test` runs `-n auto --dist loadgroup`) ---------------------------------
_NOTEBOOK_GROUP = "notebooks"
_BEFORE_NOTEBOOKS = (
    "tests/test_trust.py::test_readme_evaluation_overrides_run_end_to_end_on_the_quick_profile",
)
"""Tests that run in the notebooks' group, before them: this one trains the quick profile's runs
(through notebook 03) in the session's data folder, which the notebooks then reuse."""


_LONG_GROUP = "tests/test_idempotent.py"
"""The longest module after the notebooks: started first on another worker."""

_HEAVY_GROUPS = ("tests/test_trust.py", "tests/test_studies.py", "tests/test_batched.py",
                 "tests/test_agents.py", "tests/test_report.py", "tests/test_stats.py",
                 "tests/test_benchmark.py", "tests/test_report_inputs.py",
                 "tests/test_policy_eval.py", "tests/test_limit.py", "tests/test_procs.py",
                 "tests/test_plan.py", "tests/test_parallel_ray.py", "tests/test_evaluation.py")
"""The next longest modules (measured with ``--durations``, 2026-12-20, AMD EPYC family 25,
2 cores), longest first: handed out before the short ones, so that no long module is left to
run alone at the end (longest-processing-time-first scheduling)."""


def _group(item) -> str:  # noqa: ANN001 - a pytest Item
    nodeid = item.nodeid.split("@")[0]
    if nodeid.endswith(".ipynb") or ".ipynb::" in nodeid or nodeid in _BEFORE_NOTEBOOKS:
        return _NOTEBOOK_GROUP
    return nodeid.split("::")[0]


def pytest_collection_modifyitems(config, items) -> None:  # noqa: ANN001 - pytest's hook
    """Groups for pytest-xdist's ``loadgroup``: every test module runs whole on one worker (its
    module fixtures made once), and the notebooks run in order on one worker, after the test
    that trains the runs they reuse (each worker has its own data folder). Under xdist that
    group, the longest, is collected first so that it starts first; a run without workers keeps
    pytest's order. Markers only: no test is left out or changed."""
    import pytest

    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    if getattr(config.option, "numprocesses", None):
        # the longest groups first (stable: order kept): the notebooks, then the main
        # command run twice (tests/test_idempotent.py, about 4 min), then the next longest,
        # so that none of them ends the run alone
        order = {g: k for k, g in enumerate((_NOTEBOOK_GROUP, _LONG_GROUP, *_HEAVY_GROUPS))}
        items.sort(key=lambda item: order.get(_group(item), len(order)))
