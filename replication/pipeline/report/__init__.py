"""The replication report: one row per number of the paper, the paper's value against this run.

Each row is one small function, registered in :data:`ROWS`, that reads the result tables it
needs through :class:`Context` (a missing table is an error naming it and its notebook) and
returns a typed :class:`Row`; every threshold is a named constant used both by the check and by
the rule's text. :func:`build_report` renders the rows as markdown. The paper's values come
from ``data/paper/numbers.json``.

The package's modules:

- :mod:`~replication.pipeline.report.base`: the row type, the context, the paper's numbers and
  the closed verdict vocabulary;
- :mod:`~replication.pipeline.report.text`: how numbers and controllers are written;
- one module per family of rows: :mod:`~replication.pipeline.report.model`, ``learning``,
  ``fuel``, ``road`` (with the limit), ``behaviour``, ``studies``;
- :mod:`~replication.pipeline.report.rows`: :data:`ROWS`, in the report's order;
- :mod:`~replication.pipeline.report.render` and ``appendix``: the markdown.

Everything the single module ``report.py`` defined is importable from here as before.
"""

from __future__ import annotations

from replication.pipeline.report.appendix import _ablations_section as _ablations_section
from replication.pipeline.report.appendix import _controllers_section as _controllers_section
from replication.pipeline.report.appendix import _mean_ci as _mean_ci
from replication.pipeline.report.appendix import _minutes as _minutes
from replication.pipeline.report.appendix import _studies as _studies
from replication.pipeline.report.appendix import _studies_section as _studies_section
from replication.pipeline.report.appendix import _study_line as _study_line
from replication.pipeline.report.appendix import user_overrides
from replication.pipeline.report.base import (
    VERDICTS,
    Context,
    Row,
    paper_numbers,
    verdict_class,
)
from replication.pipeline.report.base import _paper as _paper
from replication.pipeline.report.base import _value as _value
from replication.pipeline.report.behaviour import (
    row_behaviour,
)
from replication.pipeline.report.fuel import (
    F5_RUNNING,
    F5_SHARE,
    FUEL_TOLERANCE_PP,
    row_f5,
    row_r_fuel,
    row_r_fuel_convention,
    row_r_fuel_decomposed,
    row_r_fuel_references,
    row_r_fuel_trainstates,
    row_r_reward,
)
from replication.pipeline.report.fuel import _fuel_verdict as _fuel_verdict
from replication.pipeline.report.fuel import _headline as _headline
from replication.pipeline.report.fuel import _seed_details as _seed_details
from replication.pipeline.report.learning import (
    F4_DQN_BY,
    F4_DYNA_BY,
    F4_MIN_BUDGET,
    RANDOM_HARD,
    row_f4,
)
from replication.pipeline.report.learning import _f4_headline as _f4_headline
from replication.pipeline.report.learning import _f4_verdict as _f4_verdict
from replication.pipeline.report.learning import _timeout_free as _timeout_free
from replication.pipeline.report.model import (
    F3_KALMAN_MAX,
    F3_UNTRAINED_MIN,
    T1_TOLERANCE,
    row_f3,
    row_f3_first_step,
    row_t1_density,
    row_t1_persistence,
    row_t1_speed,
)
from replication.pipeline.report.model import _src as _src
from replication.pipeline.report.model import _t1 as _t1
from replication.pipeline.report.render import (
    CELL_MAX,
    CLAIMS,
    DECIDING,
    FINDINGS,
    README_BEGIN,
    README_END,
    anchor,
    build_report,
    provenance,
    readme_summary,
    refresh_parent,
    summary_lines,
    update_readme,
)
from replication.pipeline.report.render import _cell as _cell
from replication.pipeline.report.render import _figure_cell as _figure_cell
from replication.pipeline.report.render import _header as _header
from replication.pipeline.report.render import _headline_cell as _headline_cell
from replication.pipeline.report.render import _list as _list
from replication.pipeline.report.render import _provenance as _provenance
from replication.pipeline.report.render import _sections as _sections
from replication.pipeline.report.render import _tables as _tables
from replication.pipeline.report.render import _why as _why
from replication.pipeline.report.road import _WINDOW_METHODS as _WINDOW_METHODS
from replication.pipeline.report.road import (
    LIMIT_FINDING,
    LIMIT_ROW_ID,
    row_f6,
    row_limit,
    row_n_discharge,
    row_n_fuel,
    row_n_sweep,
    row_n_tts,
)
from replication.pipeline.report.road import _n_fuel_why as _n_fuel_why
from replication.pipeline.report.road import _per_method_windows as _per_method_windows
from replication.pipeline.report.road import _sign_verdict as _sign_verdict
from replication.pipeline.report.road import _stand_entry_text as _stand_entry_text
from replication.pipeline.report.road import _standing as _standing
from replication.pipeline.report.road import _sweep_why as _sweep_why
from replication.pipeline.report.road import _trip_set_text as _trip_set_text
from replication.pipeline.report.road import _window_row as _window_row
from replication.pipeline.report.road import _window_sensitivity as _window_sensitivity
from replication.pipeline.report.road import _window_text as _window_text
from replication.pipeline.report.rows import _WHY as _WHY
from replication.pipeline.report.rows import _WHY_LITERAL as _WHY_LITERAL
from replication.pipeline.report.rows import (
    ROWS,
    report_rows,
)
from replication.pipeline.report.studies import (
    POLICY_ARMS,
    STUDY_METRIC,
    STUDY_NEVER,
    row_f4_studies,
    row_standing_studies,
    study_standing,
)
from replication.pipeline.report.studies import _content_why as _content_why
from replication.pipeline.report.studies import _f4_why as _f4_why
from replication.pipeline.report.studies import _largest_gap as _largest_gap
from replication.pipeline.report.studies import _policy_why as _policy_why
from replication.pipeline.report.studies import _share as _share
from replication.pipeline.report.studies import _speed as _speed
from replication.pipeline.report.studies import _standing_why as _standing_why
from replication.pipeline.report.studies import _study as _study
from replication.pipeline.report.studies import _timeout_shares as _timeout_shares
from replication.pipeline.report.text import _LABELS as _LABELS
from replication.pipeline.report.text import _ORDER as _ORDER
from replication.pipeline.report.text import (
    COLUMNS,
    clip,
    readable,
    vs_krauss,
)
from replication.pipeline.report.text import _change as _change
from replication.pipeline.report.text import _ci as _ci
from replication.pipeline.report.text import _finite as _finite
from replication.pipeline.report.text import _fmt as _fmt
from replication.pipeline.report.text import _k as _k
from replication.pipeline.report.text import _less as _less
from replication.pipeline.report.text import _methods as _methods
from replication.pipeline.report.text import _per_method as _per_method

__all__ = [
    "build_report", "provenance", "Row", "Context", "ROWS", "paper_numbers", "report_rows",
    "summary_lines", "readme_summary", "update_readme", "verdict_class", "CLAIMS", "FINDINGS",
    "VERDICTS", "DECIDING", "clip", "vs_krauss", "anchor", "refresh_parent", "user_overrides",
    "readable",
    "COLUMNS", "CELL_MAX", "F3_KALMAN_MAX", "F3_UNTRAINED_MIN", "F4_DQN_BY", "F4_DYNA_BY",
    "F4_MIN_BUDGET", "F5_RUNNING", "F5_SHARE", "FUEL_TOLERANCE_PP", "LIMIT_FINDING",
    "LIMIT_ROW_ID", "POLICY_ARMS", "RANDOM_HARD", "README_BEGIN", "README_END", "STUDY_METRIC",
    "STUDY_NEVER", "T1_TOLERANCE", "row_behaviour", "row_f3", "row_f3_first_step", "row_f4",
    "row_f4_studies", "row_f5", "row_f6", "row_limit", "row_n_discharge", "row_n_fuel",
    "row_n_sweep", "row_n_tts", "row_r_fuel", "row_r_fuel_convention", "row_r_fuel_decomposed",
    "row_r_fuel_references", "row_r_fuel_trainstates", "row_r_reward", "row_standing_studies",
    "row_t1_density", "row_t1_persistence", "row_t1_speed", "study_standing",
]
