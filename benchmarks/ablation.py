"""The planner ablation: one real ``dvc exp run`` per row, then the table of their metrics.

    dvc repro                                     # the committed config: the `final` row
    python benchmarks/ablation.py run [ROW ...]   # queue the other rows and run them, 2 at a time
    python benchmarks/ablation.py table           # print the Markdown table of what ran
    python benchmarks/ablation.py run-stop        # the stopping mechanisms, one at a time on 2 threads
    python benchmarks/ablation.py stop-table      # their table: no length given, and the paper's masked protocol

Each row is the committed ``params.yaml`` with the ``-S`` overrides listed in ``ROWS``,
queued as ``dvc exp run --queue -n abl-<row> -S ...`` and run by ``dvc queue start``,
each in its own temporary copy of the repository; stages whose inputs did not change
(generate, split and, but for ``lidar.context``, train-embedding) come from DVC's run
cache. Every row's training is an MLflow run tagged ``dvc_exp_name=abl-<row>``.
Two rows run at once with one thread each: on a 2-core CPU that trains about a third
faster than one row at a time on two threads.

Every metric is the protocol a robot runs (no length given), beside the paper's masked
protocol's test pose success where the run has it. ``table`` reads the metrics of every
experiment from the ``summary.json`` that its evaluate run logged to MLflow (the ``final`` row: the workspace's ``eval/summary.json``)
and the train-trajectory time from MLflow (the sum of the per-epoch
``trajectory/seconds``; for ``final``, of the workspace's latest run). Select on the ``val`` column; the test and zero-shot
columns are reported, not tuned on.

Each row is also compared with the committed config (the workspace, ``final``) on the same test
samples, from the model's per-sample outcomes in each experiment's ``eval/test.npz`` (read from
DVC's cache with ``dvc.api``): the difference in test pose success in points with its paired
bootstrap 95% interval, and the exact McNemar p-value (``zstl.evaluation.stats``). A row whose
test samples are not the workspace's gets ``-``: a paired comparison needs the same samples.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from zstl.evaluation import stats
from zstl.tracking.runs import WORKSPACE

REPO = Path(__file__).resolve().parent.parent

# The paper's planner as committed before the planner work: [CLS] token, no FiLM, plain NLL, no pose loss.
PREVIOUS = {
    "trajectory.text_pathway": "cls",
    "trajectory.text_tokens": "1",
    "trajectory.film": "false",
    "trajectory.nll_beta": "0.0",
    "w_pose": "0.0",
    "trajectory.lr": "0.0001",
    "trajectory.warmup_epochs": "0",
    "trajectory.grad_clip": "null",
}

ROWS: dict[str, dict[str, str]] = {
    "previous": PREVIOUS,
    "previous+adapter": {**PREVIOUS, "trajectory.text_pathway": "adapter", "trajectory.text_tokens": "4"},
    "previous+film": {**PREVIOUS, "trajectory.film": "true"},
    "previous+pose": {**PREVIOUS, "w_pose": "1.0"},
    "previous+beta_nll": {**PREVIOUS, "trajectory.nll_beta": "0.5"},
    "previous+lr": {**PREVIOUS, "trajectory.lr": "0.0005", "trajectory.warmup_epochs": "2", "trajectory.grad_clip": "1.0"},
    "final": {},  # the committed params.yaml: `dvc repro`, the workspace
    "final,w_coll=0": {"w_coll": "0.0"},
    "final,lidar=future": {"lidar.context": "future"},
}


# How the planner says it is done (experiments ``stop-<row>``): each row sets both switches.
STOP_ROWS: dict[str, dict[str, str]] = {
    "none": {"trajectory.supervise_padding": "false", "trajectory.stop_head": "false"},
    "pad": {"trajectory.supervise_padding": "true", "trajectory.stop_head": "false"},
    "head": {"trajectory.supervise_padding": "false", "trajectory.stop_head": "true"},
    "both": {"trajectory.supervise_padding": "true", "trajectory.stop_head": "true"},
}


def _name(row: str) -> str:
    return "abl-" + "".join(c if c.isalnum() or c == "-" else "-" for c in row)


def queue_and_run(rows: dict[str, dict[str, str]], jobs: int) -> None:
    """Queue one experiment per name -> overrides and run them ``jobs`` at a time (one thread each
    when more than one runs at once)."""
    for name, overrides in rows.items():
        command = ["dvc", "exp", "run", "--queue", "-n", name, *(["-S", "trajectory.num_threads=1"] if jobs > 1 else [])]
        for key, value in overrides.items():
            command += ["-S", f"{key}={value}"]
        print("+", " ".join(command), flush=True)
        subprocess.run(command, cwd=REPO, check=True)
    # each experiment imports zstl from its own copy's src/, not from the editable install's
    # workspace, so that editing the workspace while the queue runs changes none of them
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, ["src", os.environ.get("PYTHONPATH")])))
    subprocess.run(["dvc", "queue", "start", "-j", str(jobs)], cwd=REPO, check=True, env=env)
    while True:  # `dvc queue start` returns at once; wait for the workers
        status = subprocess.run(["dvc", "queue", "status"], cwd=REPO, capture_output=True, text=True).stdout
        if not any(word in status for word in ("Running", "Queued")):
            break
        time.sleep(30)
    print(status)


def rows_main(argv: list[str], script: str, rows: dict[str, dict[str, str]], table: Callable[[], str]) -> None:
    """``run [ROW ...]`` (queue the rows, all by default, and run them one at a time) or ``table``;
    both print the table."""
    if not argv or argv[0] not in ("run", "table"):
        sys.exit(f"usage: python benchmarks/{script} run [ROW ...] | table")
    if argv[0] == "run":
        names = argv[1:] or list(rows)
        unknown = [n for n in names if n not in rows]
        if unknown:
            sys.exit(f"error: unknown rows {unknown}; rows are {list(rows)}")
        queue_and_run({n: rows[n] for n in names}, jobs=1)
    print(table())


def _succeeded() -> set[str]:
    """Names of the queued experiments that ran to the end (queued and running ones show the baseline's metrics)."""
    status = subprocess.run(["dvc", "queue", "status"], cwd=REPO, capture_output=True, text=True).stdout
    return {line.split()[1] for line in status.splitlines() if line.split()[-1:] == ["Success"]}


def _latest_run(name: str, stage: str) -> Any:
    """The latest MLflow run of ``stage`` tagged ``dvc_exp_name = name``, or None."""
    from mlflow.tracking import MlflowClient

    from zstl.tracking import EXPERIMENT, tracking_uri

    client = MlflowClient(tracking_uri=tracking_uri(REPO))
    experiment = client.get_experiment_by_name(EXPERIMENT)
    if experiment is None:
        return None
    runs = client.search_runs(
        [experiment.experiment_id],
        filter_string=f"tags.dvc_exp_name = '{name}' and tags.stage = '{stage}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return (client, runs[0]) if runs else None


def _mlflow_train_seconds(name: str) -> float | None:
    """Sum of the per-epoch ``seconds`` of the latest train-trajectory run tagged ``name``."""
    found = _latest_run(name, "train-trajectory")
    if found is None:
        return None
    client, run = found
    return sum(m.value for m in client.get_metric_history(run.info.run_id, "trajectory/seconds"))


def _summary(name: str) -> dict[str, Any] | None:
    """The evaluate summary of experiment ``name`` (``workspace``: ``eval/summary.json``)."""
    if name == "workspace":
        path = REPO / "eval" / "summary.json"
        return json.loads(path.read_text()) if path.is_file() else None
    found = _latest_run(name, "evaluate")
    if found is None:
        return _saved_summary(name)
    client, run = found
    with tempfile.TemporaryDirectory() as scratch:
        return json.loads(Path(client.download_artifacts(run.info.run_id, "summary.json", scratch)).read_text())


def _saved_summary(name: str) -> dict[str, Any] | None:
    """``eval/summary.json`` of experiment ``name`` from DVC's cache (an experiment kept with
    ``dvc exp save``, whose stages ran in the workspace with no MLflow tag), or None."""
    import dvc.api

    try:
        with dvc.api.open("eval/summary.json", repo=str(REPO), rev=name) as f:
            return json.load(f)
    except Exception:  # no such experiment or output
        return None


PAIRED_SET, PAIRED_METRIC = "test", "pose_success"  # what the paired columns compare


def _outcomes(name: str, split: str = PAIRED_SET, metric: str = PAIRED_METRIC) -> tuple[np.ndarray, np.ndarray] | None:
    """Sample ids (N,) and the model's per-sample 0/1 ``metric`` (N,) on ``split`` of experiment ``name``
    (``workspace``: ``eval/``), or None where its ``eval/<split>.npz`` cannot be read."""
    if name == "workspace":
        path = REPO / "eval" / f"{split}.npz"
        if not path.is_file():
            return None
        data = path.read_bytes()
    else:
        import dvc.api

        try:
            with dvc.api.open(f"eval/{split}.npz", repo=str(REPO), rev=name, mode="rb") as f:
                data = f.read()
        except Exception as error:  # a missing experiment, output or cache entry: no paired columns
            print(f"{name}: no eval/{split}.npz ({type(error).__name__}: {error})", file=sys.stderr)
            return None
    with np.load(io.BytesIO(data)) as npz:
        return npz["sample_id"].astype(str), npz[metric].astype(np.float64)


def paired_cells(row: tuple[np.ndarray, np.ndarray] | None, reference: tuple[np.ndarray, np.ndarray] | None) -> list[str]:
    """The row's rate minus the reference's on the same samples, ``+3.0 [-3.6, +9.7]`` points, and the
    McNemar p-value; ``-`` for both where either is missing or their samples differ."""
    if row is None or reference is None:
        return ["-", "-"]
    (row_ids, row_outcomes), (ref_ids, ref_outcomes) = row, reference
    if len(set(row_ids)) != len(row_ids) or sorted(row_ids) != sorted(ref_ids):
        return ["-", "-"]
    a, b = row_outcomes[np.argsort(row_ids)], ref_outcomes[np.argsort(ref_ids)]  # paired by sample id
    difference = stats.paired_bootstrap(a, b)
    p = stats.mcnemar_exact(a, b)
    return [
        f"{difference.difference_pts:+.1f} [{difference.low_pts:+.1f}, {difference.high_pts:+.1f}]",
        "<0.001" if p < 0.001 else f"{p:.3f}",
    ]


PAIRED_HEADER = (f"{PAIRED_SET} pose vs final, pts [95%]", "McNemar p")


def _cell(value: Any) -> str:
    return "-" if value is None else (value if isinstance(value, str) else f"{value:.1f}")


HEADER = (
    "row",
    "val pose %",
    "test pose %",
    "test pose %, masked",
    "test stop on time %",
    "test success %",
    "word pose %",
    "word success %",
    "perception pose %",
    "perception success %",
    "FPE cm",
    "heading deg",
    "collision-free %",
    "zs_instructions pose %",
    "zs_layouts pose %",
    "train-trajectory s",
    *PAIRED_HEADER,
)


def table() -> str:
    done, reference = _succeeded(), _outcomes("workspace")
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    for row in ROWS:
        name = "workspace" if row == "final" else _name(row)
        if name != "workspace" and name not in done:
            continue
        summary = _summary(name)
        if not summary:
            continue
        metrics = {split: parts["overall"] for split, parts in summary["trajectory"]["model"].items()}
        metrics.update({f"test_{part}": summary["trajectory"]["model"]["test"][part] for part in ("word", "perception")})
        seconds = _mlflow_train_seconds(WORKSPACE if row == "final" else name)
        t, w, p = metrics["test"], metrics["test_word"], metrics["test_perception"]
        cells = [
            row,
            metrics["val"]["pose_success_pct"],
            t["pose_success_pct"],
            summary["trajectory"].get("model_masked", {}).get("test", {}).get("overall", {}).get("pose_success_pct"),
            t.get("stop_on_time_pct"),
            t["success_pct"],
            w["pose_success_pct"],
            w["success_pct"],
            p["pose_success_pct"],
            p["success_pct"],
            t["fpe_cm"],
            t["heading_error_deg"],
            t["collision_free_pct"],
            metrics["zs_instructions"]["pose_success_pct"],
            metrics["zs_layouts"]["pose_success_pct"],
            seconds,
            *(["(reference)", "-"] if row == "final" else paired_cells(_outcomes(name), reference)),
        ]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines)


STOP_HEADER = (
    "stopping",
    "val pose %",
    "test pose %",
    "test pose %, masked",
    "test stop on time %",
    "overshoot median cm / deg",
    "test FPE cm",
    "test collision-free %",
    "closed loop pose % / executed steps",
    "zs_instructions pose %",
    "train-trajectory s",
    *PAIRED_HEADER,
)


def stop_table() -> str:
    """The stopping rows: the model open loop with no length given, beside the paper's masked
    protocol of the same run, and closed loop on test; each against the committed config (the workspace)
    on the same test samples."""
    done, reference = _succeeded(), _outcomes("workspace")
    lines = ["| " + " | ".join(STOP_HEADER) + " |", "|" + "---|" * len(STOP_HEADER)]
    for row in STOP_ROWS:
        name = f"stop-{row}"
        summary = _summary(name) if name in done else None
        if not summary:
            continue
        model = {split: parts["overall"] for split, parts in summary["trajectory"]["model"].items()}
        t, closed = model["test"], summary["closed_loop"]["model"]["overall"]
        cells = [
            row,
            model["val"]["pose_success_pct"],
            t["pose_success_pct"],
            summary["trajectory"]["model_masked"]["test"]["overall"]["pose_success_pct"],
            t["stop_on_time_pct"],
            f"{t['overshoot_cm_median']:.1f} / {t['overshoot_deg_median']:.1f}",
            t["fpe_cm"],
            t["collision_free_pct"],
            f"{closed['pose_success_pct']:.1f} / {closed['executed_steps']:.1f}",
            model["zs_instructions"]["pose_success_pct"],
            _mlflow_train_seconds(name),
            *paired_cells(_outcomes(name), reference),
        ]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    commands = ("run", "table", "run-stop", "stop-table")
    if not argv or argv[0] not in commands:
        sys.exit("usage: python benchmarks/ablation.py run [ROW ...] | table | run-stop | stop-table")
    if argv[0] in ("table", "stop-table"):
        print(table() if argv[0] == "table" else stop_table())
        return
    if argv[0] == "run-stop":
        queue_and_run({f"stop-{row}": overrides for row, overrides in STOP_ROWS.items()}, jobs=1)
        print(stop_table())
        return
    unknown = [r for r in argv[1:] if r not in ROWS]
    if unknown:
        sys.exit(f"error: unknown rows {unknown}; rows are {list(ROWS)}")
    queue_and_run({_name(r): ROWS[r] for r in (argv[1:] or list(ROWS)) if r != "final"}, jobs=2)
    print(table())


if __name__ == "__main__":
    main(sys.argv[1:])
