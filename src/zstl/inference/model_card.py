"""The model card of a registered planner version: Markdown, from evaluate's summary.

What the planner plans, its inputs and outputs, the evaluation protocol, the results
(each rate with its 95% Wilson score interval, from the rate and its sample count),
the limits the results show, and the training data with its DVC hashes.
``zstl.inference.registry.publish`` logs it as ``model_card.md`` of the logged model and makes it
the version's description.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from zstl.schema import names
from zstl.config import Params

CARD_FILE = "model_card.md"
MAX_DESCRIPTION = 5000  # the registry's longest version description (its SQL column)
Z_95 = 1.959963984540054  # the standard normal quantile of a two-sided 95% interval

# The results: (the set and protocol, the path of the metric's block in the summary, the
# metric's path in the block). Each block holds ``n``, the samples its rates count.
TEST = ("trajectory", names.MODEL, names.TEST, names.OVERALL)
RESULTS = (
    ("test, open loop", TEST, ("pose_success_pct",)),
    ("test, open loop", TEST, ("success_pct",)),
    ("test, open loop", TEST, ("collision_free_pct",)),
    ("test, open loop", TEST, ("stop_on_time_pct",)),
    ("test, open loop", TEST, ("fpe_cm",)),
    ("test, the paper's masked protocol", ("trajectory", names.masked(names.MODEL), names.TEST, names.OVERALL), ("pose_success_pct",)),
    ("val (where configurations are chosen)", ("trajectory", names.MODEL, names.VAL, names.OVERALL), ("pose_success_pct",)),
    ("zs_instructions (held-out phrasings)", ("trajectory", names.MODEL, names.ZS_INSTRUCTIONS, names.OVERALL), ("pose_success_pct",)),
    ("zs_layouts (held-out layout family)", ("trajectory", names.MODEL, names.ZS_LAYOUTS, names.OVERALL), ("pose_success_pct",)),
    ("zs_values (held-out distances and angles)", ("trajectory", names.MODEL, names.ZS_VALUES, names.OVERALL), ("pose_success_pct",)),
    ("zs_val (held-out phrasings, where language changes are chosen)", ("trajectory", names.MODEL, names.ZS_VAL, names.OVERALL), ("pose_success_pct",)),
    ("test, closed loop", ("closed_loop", names.MODEL, names.OVERALL), ("pose_success_pct",)),
    ("test, closed loop with the safety filter", ("closed_loop", names.MODEL_SAFETY, names.OVERALL), ("collision_free_pct",)),
    ("test, blind baseline", ("trajectory", names.BLIND, names.TEST, names.OVERALL), ("pose_success_pct",)),
    ("test, expert (a check of the evaluator)", ("trajectory", names.EXPERT, names.TEST, names.OVERALL), ("pose_success_pct",)),
    ("test, embedding mode", ("embedding", names.TEST), ("zero_shot_accuracy_pct", "text")),
)  # fmt: skip
METRICS = {
    "pose_success_pct": "pose success (%)",
    "success_pct": "success: final position error under the threshold (%)",
    "collision_free_pct": "collision-free (%)",
    "stop_on_time_pct": "stop on time (%)",
    "fpe_cm": "mean final position error (cm)",
    "zero_shot_accuracy_pct": "zero-shot 11-way category accuracy from text (%)",
}
WEAKEST = 3  # categories the limits name
PROTOCOL = ("success_threshold_cm", "heading_threshold_deg", "stop_tolerance_steps", "replan_every", "replan_horizon", "max_steps")


def wilson_interval(rate_pct: float, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval, in percent, of a rate of ``rate_pct`` percent over ``n`` samples."""
    if n < 1 or not 0.0 <= rate_pct <= 100.0:
        raise ValueError(f"a rate needs n >= 1 samples and 0-100 percent, got {rate_pct}% of {n}")
    p, z2 = rate_pct / 100.0, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return 100.0 * max(0.0, centre - half), 100.0 * min(1.0, centre + half)


def _find(tree: Mapping[str, Any], path: tuple[str, ...]) -> Any:
    """The value at ``path`` in nested mappings; None where a part is missing (a row not evaluated)."""
    for key in path:
        if not isinstance(tree, Mapping) or key not in tree:
            return None
        tree = tree[key]
    return tree


def results_rows(summary: Mapping[str, Any]) -> list[tuple[str, str, float, tuple[float, float] | None, int]]:
    """(set, metric, value, its 95% interval where it is a rate, n) of each evaluated ``RESULTS`` entry."""
    rows = []
    for what, block_path, metric in RESULTS:
        block = _find(summary, block_path)
        value = _find(block or {}, metric)
        if value is None:
            continue
        n = int(block["n"])
        interval = wilson_interval(value, n) if metric[0].endswith("_pct") else None
        rows.append((what, METRICS[metric[0]], float(value), interval, n))
    return rows


def _results(summary: Mapping[str, Any]) -> list[str]:
    lines = ["| set | metric | value | 95% interval | n |", "|---|---|---|---|---|"]
    for what, metric, value, interval, n in results_rows(summary):
        shown = f"{interval[0]:.1f}–{interval[1]:.1f}" if interval else "—"
        lines.append(f"| {what} | {metric} | {value:.1f} | {shown} | {n} |")
    return lines


def _limits(summary: Mapping[str, Any]) -> list[str]:
    """The limits the results show, then those of the design."""
    lines = []
    per_category = _find(summary, ("trajectory", names.MODEL, names.TEST, names.PER_CATEGORY)) or {}
    weakest = sorted(per_category.items(), key=lambda item: item[1]["pose_success_pct"])[:WEAKEST]
    if weakest:
        named = ", ".join(f"`{c}` {m['pose_success_pct']:.0f}% (n = {m['n']})" for c, m in weakest)
        lines.append(f"* The weakest categories on test (pose success, open loop): {named}.")
    test, closed = _find(summary, TEST), _find(summary, ("closed_loop", names.MODEL, names.OVERALL))
    if test and closed:
        lines.append(
            f"* Closed loop (replanning from fresh observations) reaches {closed['pose_success_pct']:.1f}% pose "
            f"success against {test['pose_success_pct']:.1f}% open loop: its training data observes the robot at the start of a task only."
        )
    phrasings = _find(summary, ("trajectory", names.MODEL, names.ZS_INSTRUCTIONS, names.OVERALL))
    if test and phrasings:
        lines.append(
            f"* Phrasings it was not trained on: {phrasings['pose_success_pct']:.1f}% pose success on `zs_instructions` "
            f"against {test['pose_success_pct']:.1f}% on test."
        )
    return lines + [
        "* A simulated world only: procedural 2-D indoor arenas, a unicycle disc robot, rendered depth and LiDAR. "
        "It has not been tried on a real robot or real sensors.",
        "* Templated English instructions of eleven task categories; anything else is out of its distribution.",
        "* The safety filter screens the plan against the robot's own LiDAR, not the true scene, and stops the robot "
        "where no candidate is clear: it lowers the collision rate, it guarantees nothing.",
    ]


def _training_data(params: Params, datasets: Mapping[str, str], provenance: Mapping[str, str]) -> list[str]:
    world, trajectory = params.world, params.trajectory
    lines = [
        f"Generated by `zstl generate` (seed {params.seed}): {world.num_samples} samples of eleven categories in "
        f"{world.arena_size:g} m arenas of every layout family but `{world.zs_layout_family}`, with held-out "
        "phrasings and parameter values kept for the zero-shot sets; split {params.split.train:g} / "
        f"{params.split.val:g} / {params.split.test:g} into train, val and test. The planner was trained on train "
        f"for {trajectory.epochs} epochs, the epoch of lowest val loss kept; text model `{params.text.model}`, "
        f"LiDAR context `{params.lidar.context}`.",
        "",
        "| set | DVC hash (md5, as `dvc.lock` records it) |",
        "|---|---|",
    ]
    lines += [f"| {name} | `{digest}` |" for name, digest in datasets.items()]
    return lines + ["", *(f"* {key}: `{value}`" for key, value in provenance.items())]


def model_card(
    summary: Mapping[str, Any] | None,
    params: Params,
    datasets: Mapping[str, str],
    provenance: Mapping[str, str],
) -> str:
    """The card of a planner trained with ``params`` on ``datasets`` (name -> DVC hash), evaluated
    as ``summary`` (evaluate's ``summary.json``; None: not evaluated); ``provenance``: what else
    identifies it (the git commit, the params' hash), listed under the training data."""
    meta = (summary or {}).get("meta", {})
    setting = {k: meta.get(k, getattr(params.evaluate, k)) for k in PROTOCOL}  # evaluate's, else the training's
    results = _results(summary) if summary else ["No evaluation was given when this version was registered."]
    sections = [
        "# zstl-planner: model card",
        "",
        "## What it plans",
        "",
        "A robot's next 5 seconds in a simulated 2-D indoor arena: from one scene (its walls and obstacles, the "
        "robot's start pose and the path that brought it there) and one English instruction (\"take the next "
        "left\"), 50 steps of unicycle velocity commands `[v, 0, omega]` with a Gaussian per step and a stop "
        "head that ends the plan where the task is done, screened by a LiDAR safety filter. The robot's depth "
        "image and LiDAR scans are rendered from the scene, as the training data's were.",
        "",
        "## Inputs and outputs",
        "",
        "A DataFrame (or `dataframe_records`) with the string columns `scene` (the `zstl predict --scene` JSON "
        "text) and `instruction`, one row per plan; the param `safety` (bool) turns the filter on or off. "
        "Each row gets one plan: `mu`, `sigma` and `commands` (50x3), `poses` (51x3), `plan_steps`, `stop_step`, "
        "`final_pose`, `stopped`, `min_clearance_m`, `collision_free`, `filtered`, `candidates_clear`, `fallback`, "
        "`start`, `instruction`, `source`. A bad row is refused (HTTP 400) with a message naming it.",
        "",
        "## Protocol",
        "",
        "Every plan is executed as a robot executes it, for its own steps (no ground-truth length), on the "
        "held-out test split and on two zero-shot sets. *Success*: the final position within "
        f"{setting['success_threshold_cm']:g} cm of the expert's; *pose success* also needs the final heading "
        f"within {setting['heading_threshold_deg']:g} degrees; *stop on time*: the plan stands still within "
        f"{setting['stop_tolerance_steps']} steps of the expert's stop. Closed loop replans every "
        f"{setting['replan_every']} steps from fresh observations, for at most {setting['max_steps']} steps, "
        f"with a {setting['replan_horizon']} horizon. "
        "*Masked* is the paper's protocol: the plan executed for the expert's number of steps. Intervals: "
        "Wilson score, 95%, from the rate and its n.",
        "",
        "## Results",
        "",
        *results,
        "",
        "## Known limits",
        "",
        *_limits(summary or {}),
        "",
        "## Training data",
        "",
        *_training_data(params, datasets, provenance),
    ]
    return "\n".join(sections) + "\n"


def description(card: str, card_uri: str, limit: int = MAX_DESCRIPTION) -> str:
    """The version's description: the card, cut at the last section that fits in ``limit``
    characters, with where the whole card is."""
    pointer = f"\n\nThe whole card: `{card_uri}`.\n"
    if len(card) + len(pointer) <= limit:
        return card + pointer
    head = card[: limit - len(pointer)]
    cut = head.rfind("\n## ")
    return (head[:cut] if cut > 0 else head).rstrip() + pointer
