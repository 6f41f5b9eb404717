"""The behaviour row B-standing: where each controller makes the platoon stand."""

from __future__ import annotations

from replication.pipeline.report.base import Context, Row
from replication.pipeline.report.text import (
    _LABELS,
    _ORDER,
    _finite,
)


def row_behaviour(ctx: Context) -> Row | None:
    """B-standing: where each controller makes the platoon stand."""
    parts = []
    for m in ("krauss", *_ORDER):
        r = ctx.method("evaluation_summary", m)
        if _finite(r, "stand_two_mean"):
            parts.append(f"{_LABELS[m]} {r['stand_three_mean']:.1f} / {r['stand_two_mean']:.1f}"
                         f" (timeouts {100 * r['timed_out_mean']:.0f} %)")
    if not parts:
        return None
    sp = ctx.profile.evaluation.standing_speed
    return Row(id="B-standing", paper="(not in the paper)",
               ours=f"steps per episode with the platoon below {sp:g} m/s, front before / past "
                    "the lane drop: " + "; ".join(parts),
               verdict="see N-TTS", short="blocks a lane: its cost is in N-TTS",
               headline="steps per episode standing past the drop: " + ", ".join(
                   f"{_LABELS[m]} {ctx.method('evaluation_summary', m)['stand_two_mean']:.1f}"
                   for m in ("dyna", "dqn", "krauss")
                   if _finite(ctx.method("evaluation_summary", m), "stand_two_mean")),
               rule="mean over the held-out states (and seeds)",
               rests_on="A19", figure=ctx.figure("trajectories"),
               why="a platoon standing past the drop blocks one of the two remaining lanes; "
                   "its cost to the road is in N-TTS and N-sweep")
