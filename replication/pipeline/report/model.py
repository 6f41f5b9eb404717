"""The model's rows: its one-step errors (Table 1), its error over time (Fig. 3), where
Fig. 3's peak comes from, and the model against persistence ("nothing changes").

Each threshold is a named constant used both by the check and by the rule's text.
"""

from __future__ import annotations

from replication.pipeline.report.base import Context, Row, _paper, _value, paper_numbers

T1_TOLERANCE = 0.5
"""T1 rows agree if ours is within this fraction of the paper's value."""


F3_KALMAN_MAX = 1.5
"""F3: the Kalman-updated error must stay below this, m/s."""


F3_UNTRAINED_MIN = 2.0
"""F3: the untrained error must stay above this, m/s."""


def _t1(ctx: Context, qid: str, quantity: str) -> Row:
    paper = _value(qid, "value")
    unit = paper_numbers()[qid]["values"]["unit"]
    if "dyna" in ctx.algos and ctx.has("table1_policy"):
        t1, src = ctx.read("table1_policy"), "the Dyna-Q policies' evaluation episodes"
    else:
        t1, src = ctx.read("table1_krauss"), "the Krauss-driven platoon"
    r = t1[t1["quantity"] == quantity].iloc[0]
    ours = r["kalman_abs"]
    verdict = "agree" if abs(ours - paper) <= T1_TOLERANCE * paper else "differ"
    return Row(id=qid, paper=_paper(qid),
               ours=f"{ours:.3f} {unit} ({100 * r['kalman_rel_max']:.1f} % of R0/V0; "
                    f"untrained {r['untrained_abs']:.3f}), on {src}",
               verdict=verdict,
               headline=f"{ours:.3f} {unit} (untrained parameters {r['untrained_abs']:.3f})",
               rule=f"agree if within ±{100 * T1_TOLERANCE:.0f} % of the paper's value",
               why_key="" if verdict == "agree" or qid != "T1-speed"
               else ("lower" if ours < paper else "higher"),
               rests_on="A7, M4-M7, docs/validation.md")


def row_t1_density(ctx: Context) -> Row:
    """T1-density: the model's density error (Table 1)."""
    return _t1(ctx, "T1-density", "Density")


def row_t1_speed(ctx: Context) -> Row:
    """T1-speed: the model's speed error (Table 1)."""
    return _t1(ctx, "T1-speed", "Speed")


def row_f3(ctx: Context) -> Row:
    """F3: the speed error over time, Kalman-updated against untrained parameters."""
    name = "errors_policy" if "dyna" in ctx.algos and ctx.has("errors_policy") else "errors_krauss"
    err = ctx.read(name)
    per_step = err.groupby(["params", "step"])["speed_abs"].mean().unstack(0)
    kal_max = float(per_step["kalman"].max())
    unt_min, unt_max = float(per_step["untrained"].min()), float(per_step["untrained"].max())
    ok = kal_max < F3_KALMAN_MAX and unt_min > F3_UNTRAINED_MIN
    return Row(id="F3", paper=_paper("F3"),
               ours=f"Kalman max {kal_max:.2f} m/s; untrained {unt_min:.2f}-{unt_max:.2f} m/s",
               verdict="agree" if ok else "differ",
               rule=f"agree if Kalman max < {F3_KALMAN_MAX:g} and untrained min > "
                    f"{F3_UNTRAINED_MIN:g} m/s",
               rests_on="M5", figure=ctx.figure("speed_error"))


def _src(ctx: Context) -> tuple[str, str]:
    """Which episodes the model rows use: the Dyna-Q policies' if evaluated, else Krauss's."""
    if "dyna" in ctx.algos and ctx.art.has("predictors", src="policy"):
        return "policy", "the Dyna-Q policies' evaluation episodes"
    return "krauss", "the Krauss-driven platoon"


def row_t1_persistence(ctx: Context) -> Row | None:
    """T1 vs persistence: at which horizon, if any, the model beats "nothing changes"."""
    if not ctx.art.has("predictors", src="krauss"):
        return None
    src, label = _src(ctx)
    pr = ctx.read("predictors", src=src)
    kal = pr[pr["predictor"] == "kalman"].sort_values("horizon")
    if kal.empty:
        return None
    first = {q: next((int(h) for h, r in zip(kal["horizon"], kal[f"{q}_vs_persistence"],
                                             strict=True) if r < 1.0), None)
             for q in ("density", "speed")}
    h1 = kal.iloc[0]
    ratios = "; ".join(f"h = {int(h)}: density {d:.2f}, speed {v:.2f}" for h, d, v in
                       zip(kal["horizon"], kal["density_vs_persistence"],
                           kal["speed_vs_persistence"], strict=True))

    def when(q: str) -> str:
        return f"from h = {first[q]}" if first[q] is not None else "at no horizon"

    unt = pr[pr["predictor"] == "untrained"]
    unt_txt = ""
    if len(unt):
        best = unt[["density_vs_persistence", "speed_vs_persistence"]].min()
        unt_txt = (f"; untrained parameters: best ratios density {best.iloc[0]:.2f}, speed "
                   f"{best.iloc[1]:.2f}")
    return Row(id="T1 vs persistence", paper="(not in the paper: Table 1 has no naive "
                                             "predictor)",
               ours=f"one step on {label}: model {h1['density_abs']:.3f} veh/cell and "
                    f"{h1['speed_abs']:.3f} m/s against persistence (s(k+1) = s(k)) "
                    f"{h1['density_abs'] / h1['density_vs_persistence']:.3f} and "
                    f"{h1['speed_abs'] / h1['speed_vs_persistence']:.3f}; Kalman error over "
                    f"persistence's by open-loop horizon: {ratios}{unt_txt}",
               verdict=f"the model beats persistence on density {when('density')}, on speed "
                       f"{when('speed')}",
               headline=f"model error / persistence error one step ahead: density "
                        f"{h1['density_vs_persistence']:.2f}, speed "
                        f"{h1['speed_vs_persistence']:.2f} (below 1: the model is better)",
               rule="the first horizon at which the Kalman-updated model's mean absolute "
                    "error is below persistence's",
               rests_on="M4-M7, docs/validation.md", figure=ctx.figure("multistep_predictors"),
               why="one step ahead the cells barely change, so predicting no change is hard to "
                   "beat; the model's first-order dynamics pay off only over several steps, "
                   "which is what Dyna-Q's one-step planning never uses")


def row_f3_first_step(ctx: Context) -> Row | None:
    """F3's peak: how much of the Kalman curve's maximum is its first, un-updated step."""
    if not ctx.art.has("fig3_summary", src="krauss"):
        return None
    f3 = ctx.read("fig3_summary", src="krauss").set_index(["params", "steps"])
    try:
        allk, rest = f3.loc[("kalman", "all")], f3.loc[("kalman", "from step 2")]
    except KeyError:
        return None
    thr = float(allk["threshold"])
    return Row(id="F3 first step", paper=_paper("F3"),
               ours=f"on the Krauss-driven platoon, the paper's order (predict, then update): "
                    f"Kalman max {allk['speed_max']:.2f} m/s at step "
                    f"{int(allk['speed_max_step'])}, above {thr:g} m/s at "
                    f"{100 * allk['share_above_threshold']:.1f} % of the steps; without the "
                    f"first step: max {rest['speed_max']:.2f} m/s (step "
                    f"{int(rest['speed_max_step'])}), mean {rest['speed_mean']:.2f} m/s",
               verdict=("the only step above the threshold is the first"
                        if allk["speed_max"] >= thr > rest["speed_max"] else
                        "no step is above the threshold" if allk["speed_max"] < thr else
                        "steps after the first are above the threshold too"),
               headline=f"Kalman max {allk['speed_max']:.2f} m/s at step "
                        f"{int(allk['speed_max_step'])}; {rest['speed_max']:.2f} m/s from step 2",
               rule=f"the Kalman curve's maximum with and without step 1, against {thr:g} m/s",
               rests_on="M5", figure=ctx.figure("speed_error_predictors"),
               why="step 1 is predicted with the initial V and R, before the first update")


WHY: dict[str, dict[str, str]] = {
    "T1-density": {
        "differ": "SUMO's cell counts are whole vehicles that cross cell boundaries at times a "
                  "first-order model cannot know, so errors well below 1 veh/cell per cell and "
                  "step are out of reach; the paper's normalisation of 0.12 is not stated "
                  "(docs/validation.md)",
        "agree": "the cell-transmission model tracks the counts as closely as the paper's"},
    "T1-speed": {
        "lower": "ours is lower: the calibrated jam is stationary, so the fitted V and R stay "
                 "valid all episode; the paper's road changes between jam and free flow",
        "higher": "ours is higher: the first-order linear speed-density relation misses the "
                  "stop-and-go waves of the Krauss jam",
        "agree": "the Kalman-fitted linear speed-density relation tracks the cell speeds"},
    "F3": {
        "differ": "the untrained error is around 2 m/s but the paper's peaks above 4 m/s (steps "
                  "100 and 200) come with jam/free-flow transitions our stationary jam lacks",
        "agree": "the Kalman filter adapts V and R to the congested road"},
}
"""The rows' interpretations by row id and key (``why_key``, else by the verdict),
used where a row gives no measured ``why`` (:func:`replication.pipeline.report.render._why`)."""


WHY_LITERAL: dict[str, dict[str, str]] = {
    "T1-speed": {
        "lower": "ours is lower: the literal road never congests (A11), so speeds stay near "
                 "the limit and are easy to predict"},
    "F3": {
        "differ": "the literal road flows freely (A11), so even the untrained parameters "
                  "predict the speeds within about 1 m/s"},
}
"""Interpretations that replace those of :data:`WHY` on the literal (``paper``) variant."""
