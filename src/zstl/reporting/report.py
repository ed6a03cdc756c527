"""The Markdown report of the ``plot`` stage: evaluate's metrics as tables against the paper's numbers.

The report reads in this order: the protocol, the data, the headline against the
paper, stopping per category, the perception-dependent categories against the blind baseline, the LiDAR
protocols side by side, every set's open-loop metrics, the closed loop, the
calibration of the predicted sigma, the embedding mode, and every figure. It holds no
timing (latency is in MLflow and ``logs/timings/evaluate.json``), so the same inputs give
the same bytes.
It is drawn from ``summary.json`` only, each rate with the 95% interval that evaluate gave it; the
figures are ``reporting.plots``'. The tables and
row names are ``report_tables``', the safety and embedding sections their own modules'.
"""

from __future__ import annotations

from typing import Any, Mapping

from zstl.reporting.report_embedding import embedding_section
from zstl.reporting.report_safety import safety_section
from zstl.reporting.report_tables import metric, metric_rows, ordered_rows, row_label, table
from zstl.schema.names import (
    BLIND,
    EXPERT,
    FUTURE_MODEL,
    MODEL,
    MODEL_OPEN_LOOP,
    OVERALL,
    PER_CATEGORY,
    PERCEPTION,
    TEST,
    ZERO_SHOT_SETS,
)
from zstl.sim.instructions import PERCEPTION_CATEGORIES

PAPER = {"fpe_cm": 9.97, "collision_free_pct": 65.9, "success_pct": 59.2}
HORIZON_RULES = {  # evaluate.replan_horizon: where a replanned task ends
    "receding": "A replanned task ends where the plan made last stops.",
    "shrinking": "A replanned task ends where the first plan stops, or earlier where a later plan stops first: "
    "a replan plans the rest of the task and cannot extend it.",
}
PROTOCOL_KEYS = ("fpe_cm", "collision_free_pct", "success_pct", "pose_success_pct")
PROTOCOL_NAMES = ("FPE cm", "collision-free %", "success %", "pose success %")
EXPECTED_COVERAGE = {"within_1sigma_pct": 68.3, "within_2sigma_pct": 95.4}
INTERVALS_NOTE = (
    "A rate's 95% interval over the samples is in brackets: the Wilson score interval for a 0/1 rate, "
    "the bootstrap over samples for the sigma coverage. It shows the sampling error of the set, not the "
    "spread between trainings."
)
STOP_COLUMNS = (
    ("n", "n"),
    ("stop_on_time_pct", "stop within tolerance %"),
    ("stop_error_steps_median", "stop error median (steps)"),
    ("stop_error_steps", "stop error mean (steps)"),
    ("overshoot_cm_median", "overshoot median cm"),
    ("overshoot_cm", "overshoot mean cm"),
    ("overshoot_deg_median", "overshoot median deg"),
    ("stopped_pct", "stopped %"),
    ("pose_success_pct", "pose success %"),
)


def _headline(summary: Mapping[str, Any]) -> list[str]:
    meta, trajectory = summary["meta"], summary["trajectory"]
    rows = [["paper (ZSTL)", PAPER["fpe_cm"], PAPER["collision_free_pct"], PAPER["success_pct"], None, None]]
    for name, sets in ordered_rows(trajectory):
        o = sets[TEST][OVERALL]
        rows.append(
            [row_label(name, meta), o["fpe_cm"], *(metric(o, k) for k in ("collision_free_pct", "success_pct", "pose_success_pct")), o.get("heading_error_deg")]
        )
    model = trajectory[MODEL][TEST][OVERALL]
    checks = [
        ("success", model["success_pct"] >= PAPER["success_pct"]),
        ("collision-free", model["collision_free_pct"] >= PAPER["collision_free_pct"]),
        ("FPE", model["fpe_cm"] <= PAPER["fpe_cm"]),
    ]
    verdict = ", ".join(f"{name} {'met' if ok else 'NOT met'}" for name, ok in checks)
    return [
        "## Headline: test set, open loop, against the paper",
        "",
        "Every plan is executed as a robot executes it: its own steps, up to its predicted stop, with no "
        "ground-truth length. The rows marked *the paper's masked protocol* execute the same plans for the "
        "expert's number of valid steps (the dataset's mask), as the paper evaluates; no robot has that length.",
        "",
        table(["", "mean FPE (cm)", "collision-free (%)", "success (%)", "pose success (%)", "heading error (deg)"], rows),
        "",
        f"Targets (at least the paper's numbers, with the history protocol): {verdict}.",
        "",
        INTERVALS_NOTE,
        "",
        f"Success is the paper's: final position error below {meta['success_threshold_cm']:g} cm, whatever the "
        f"heading. Pose success also needs the final heading within {meta.get('heading_threshold_deg', 10.0):g} "
        "degrees of the expert's, so an in-place turn of the wrong angle or direction fails it. The paper "
        "reports no heading, so its pose success is unknown.",
        "",
    ]


def _perception_section(trajectory: Mapping[str, Any]) -> list[str]:
    model, blind = trajectory[MODEL][TEST][PER_CATEGORY], trajectory[BLIND][TEST][PER_CATEGORY]
    rows = []
    for c in PERCEPTION_CATEGORIES:
        if c in model and c in blind:
            beats = model[c]["fpe_cm"] < blind[c]["fpe_cm"]
            rows.append(
                [
                    c,
                    model[c]["fpe_cm"],
                    blind[c]["fpe_cm"],
                    metric(model[c], "pose_success_pct"),
                    metric(blind[c], "pose_success_pct"),
                    metric(model[c], "success_pct"),
                    metric(blind[c], "success_pct"),
                    metric(model[c], "intent_success_pct"),
                    metric(blind[c], "intent_success_pct"),
                    "yes" if beats else "NO",
                ]
            )
    return [
        "## Perception-dependent categories: model against the blind baseline (test)",
        "",
        "The blind baseline replays the mean training expert of the instruction's category and parameters; "
        "it cannot see where the wall, the opening or the obstacle is. Where the instruction alone fixes the "
        "motion (forward 2 m, turn left 90 degrees, ...) it is exact, so it is the reference to beat here. "
        "Intent success checks the task itself from the scene and the executed path (`zstl.evaluation.intent`): "
        "into the opening on the named side, past the obstacle, along the corridor to the expert's final cell, "
        "stopped facing the target in the approach band; collision-free and at rest.",
        "",
        table(
            [
                "category",
                "model FPE cm",
                "blind FPE cm",
                "model pose success %",
                "blind pose success %",
                "model success %",
                "blind success %",
                "model intent %",
                "blind intent %",
                "model beats blind",
            ],
            rows,
        ),
        "",
    ]


def _sets_section(trajectory: Mapping[str, Any], meta: Mapping[str, Any]) -> list[str]:
    out = ["## All open-loop trajectory metrics", ""]
    for split in (TEST, *ZERO_SHOT_SETS):
        named = {row_label(n, meta): s[split][OVERALL] for n, s in ordered_rows(trajectory) if split in s}
        named.update(
            {
                f"{row_label(n, meta)}, perception categories": s[split][PERCEPTION]
                for n, s in ordered_rows(trajectory)
                if n in (MODEL, BLIND) and split in s
            }
        )
        out += [f"### {split}", "", metric_rows(named), ""]
    return out


def _protocol_section(trajectory: Mapping[str, Any]) -> list[str]:
    """History (what a robot has) against future (the paper's protocol) LiDAR, side by side."""
    if FUTURE_MODEL not in trajectory:
        return []
    rows = []
    for split in trajectory[MODEL]:
        history, future = (
            trajectory[MODEL][split][OVERALL],
            trajectory[FUTURE_MODEL].get(split, {}).get(OVERALL, {}),
        )
        rows.append([split, *(metric(history, k) for k in PROTOCOL_KEYS), *(metric(future, k) for k in PROTOCOL_KEYS)])
    header = ["set"] + [f"{protocol} {name}" for protocol in ("history", "future") for name in PROTOCOL_NAMES]
    return [
        "## LiDAR protocol: history against future",
        "",
        "The future protocol feeds the scans along the expert's own future path: it shows the model where it is going.",
        "",
        table(header, rows),
        "",
    ]


def _stopping_section(trajectory: Mapping[str, Any], meta: Mapping[str, Any]) -> list[str]:
    """Stopping per category on test, for the model and the blind baseline."""
    named = {}
    for row in (MODEL, BLIND):
        if TEST not in trajectory.get(row, {}):
            continue
        named[f"{row_label(row, meta)}, all"] = trajectory[row][TEST][OVERALL]
        named.update({f"{row}, {c}": m for c, m in trajectory[row][TEST][PER_CATEGORY].items()})
    rows = [[name, *(metric(m, k) for k, _ in STOP_COLUMNS)] for name, m in named.items()]
    return [
        "## Stopping (test, open loop)",
        "",
        f"The stop step of executed commands is the step after their last one with |v| or |omega| of at least "
        f"{meta.get('stop_speed', '?')} (normalised); its error is against the expert's own, and within "
        f"{meta.get('stop_tolerance_steps', '?')} steps counts. Overshoot is the distance and turn executed after the "
        f"expert's last step. *Stopped*: the last {meta.get('stopped_steps', '?')} executed steps stand still "
        "wherever the expert's do.",
        "",
        table(["", *(c[1] for c in STOP_COLUMNS)], rows),
        "",
    ]


def _calibration_section(trajectory: Mapping[str, Any]) -> list[str]:
    rows = [
        [
            "expected for a calibrated Gaussian",
            EXPECTED_COVERAGE["within_1sigma_pct"],
            EXPECTED_COVERAGE["within_2sigma_pct"],
        ]
    ]
    for name in (MODEL, FUTURE_MODEL):
        for split, s in trajectory.get(name, {}).items():
            rows.append([f"{name}, {split}", metric(s[OVERALL], "within_1sigma_pct"), metric(s[OVERALL], "within_2sigma_pct")])
    return [
        "## Calibration of the predicted sigma (v and omega)",
        "",
        "The intervals here are the percentile bootstrap over samples (each sample covers a fraction of its steps).",
        "",
        table(["", "within 1 sigma %", "within 2 sigma %"], rows),
        "",
    ]


def _closed_loop_section(summary: Mapping[str, Any]) -> list[str]:
    closed, meta = summary.get("closed_loop") or {}, summary["meta"]
    if not closed:
        return [
            "## Closed loop",
            "",
            f"Not run: {meta.get('closed_loop_note', '')}.",
            "",
        ]
    labels = {
        MODEL: "model, closed loop",
        MODEL_OPEN_LOOP: "model, open loop (same samples)",
        EXPERT: "expert replayed in closed loop (executor check)",
    }
    named = {label: closed[k][OVERALL] for k, label in labels.items() if k in closed}
    named["model, closed loop, perception categories"] = closed[MODEL][PERCEPTION]
    named["model, open loop, perception categories"] = closed[MODEL_OPEN_LOOP][PERCEPTION]
    horizon = meta.get("replan_horizon", "receding")
    return [
        f"## Closed loop ({horizon} horizon)",
        "",
        f"On {closed[MODEL][OVERALL]['n']} test samples: observe, plan, execute the first "
        f"{meta['replan_every']} steps, render a fresh depth image and LiDAR history at the new pose, repeat "
        "until the planner stops (a plan that stands still, or ends at its stop head's step, within the steps "
        f"about to be executed) or {meta.get('max_steps', '?')} steps are executed; the expert's length is never "
        f"used. {HORIZON_RULES[horizon]} Each replan sees the full instruction again, so multi-part "
        "instructions (e.g. forward_then_turn) can restart; perception-dependent ones benefit from fresh "
        "observations.",
        "",
        metric_rows(named),
        "",
    ]


def _data_section(data: Mapping[str, Any]) -> list[str]:
    split, generate = data.get("split", {}), data.get("generate", {})
    facts = [f"{k} {v}" for k, v in split.items()] + [f"{generate['samples']} samples generated" for _ in [0] if "samples" in generate]
    return ["## Data", "", "Split sizes: " + ", ".join(facts) + ".", ""] if facts else []


def report_markdown(summary: Mapping[str, Any], figures: Mapping[str, str]) -> str:
    """The report: metrics tables against the paper's numbers, and every figure (paths relative to the report)."""
    trajectory, meta = summary["trajectory"], summary["meta"]
    parts = [
        "# zstl evaluation report",
        "",
        f"Open loop executes each plan's own steps, up to its predicted stop, with no ground-truth length; the final "
        f"pose is the pose after the last executed step, against the expert's final pose (the expert stands still "
        f"after its last step). Rows marked *the paper's masked protocol* execute the plans for the expert's number "
        f"of valid steps instead. Success: final position "
        f"error below {meta['success_threshold_cm']:g} cm. Pose success: success and a final heading error below "
        f"{meta.get('heading_threshold_deg', 10.0):g} degrees. Collision-free: the robot disc (radius {meta['robot_radius']:g} m) "
        f"never overlaps an obstacle along the path, checked at {meta['collision_substeps']} points per step.",
        "",
    ]
    parts += _data_section(summary.get("data", {}))
    parts += _headline(summary)
    parts += _stopping_section(trajectory, meta)
    parts += _perception_section(trajectory)
    parts += _protocol_section(trajectory)
    parts += _sets_section(trajectory, meta)
    parts += _closed_loop_section(summary)
    parts += safety_section(summary)
    parts += _calibration_section(trajectory)
    if summary.get("embedding"):
        parts += embedding_section(summary["embedding"])
    parts += ["## Figures", ""]
    parts += [f"### {caption}\n\n![{caption}]({path})\n" for caption, path in figures.items()]
    return "\n".join(parts) + "\n"
