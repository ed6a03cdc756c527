"""The metrics tables: a non-finite metric is refused and nothing is published."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from eval_fixtures import evaluated, headline_files, set_paths, tiny_models  # noqa: F401  (fixtures)
from zstl.core.errors import UserError
from zstl.evaluation import pipeline, summary
from zstl.stages import evaluate as evaluate_stage


def test_check_finite_names_the_first_bad_metric() -> None:
    summary.check_finite({"a": {"b": [1.0, 2, None, "text"]}})
    with pytest.raises(UserError, match=r"summary\.trajectory\.model\.test\[1\] = nan"):
        summary.check_finite({"trajectory": {"model": {"test": [0.5, math.nan]}}})
    with pytest.raises(UserError, match="inf"):
        summary.check_finite({"latency": math.inf})


def test_evaluate_refuses_a_nan_metric_and_keeps_its_previous_outputs(
    evaluated: dict, tiny_dataset: dict, tiny_models: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = {p: p.read_bytes() for d in (evaluated["metrics"], evaluated["eval"]) for p in sorted(Path(d).iterdir())}
    real = pipeline.evaluate

    def poisoned(*args: object) -> tuple:
        result, arrays = real(*args)
        result["trajectory"]["model"]["test"]["overall"]["fpe_cm"] = math.nan
        return result, arrays

    monkeypatch.setattr(pipeline, "evaluate", poisoned)
    with pytest.raises(UserError, match=r"non-finite metric summary\.trajectory\.model\.test\.overall\.fpe_cm"):
        evaluate_stage.run(
            tiny_dataset["params"], **set_paths(tiny_dataset), trajectory=tiny_models["trajectory"],
            embedding=tiny_models["embedding"], future_trajectory=None, **headline_files(evaluated["metrics"]), out=evaluated["eval"],
        )  # fmt: skip
    after = {p: p.read_bytes() for d in (evaluated["metrics"], evaluated["eval"]) for p in sorted(Path(d).iterdir())}
    assert after == before
