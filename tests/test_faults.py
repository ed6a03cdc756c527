"""Fault injection: bad input and interrupted runs, one test per case.

Every refusal is checked the same way (``refused``): exit status 2, exactly one
``error:`` line on stderr naming the problem, no traceback, and the outputs of the
previous good run left byte for byte as they were (``snapshot``). Commands run
in-process through ``zstl.cli.main``; only the ``kill -9`` cases use a subprocess.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import pytest
import torch
import yaml
from mlflow.tracking import MlflowClient

from conftest import tiny_params_dict
from eval_fixtures import headline_files, tiny_models  # noqa: F401  (fixture)
from fault_fixtures import copy_generated, damage, flip_bit, rewrite_shard, shard_table
from train_fixtures import stage_args, tiny_train_params, write_params
from zstl.core import atomic
from zstl.models import checkpoint
from zstl.schema import keys
from zstl.cli import main

# ----- helpers -------------------------------------------------------------------------


def snapshot(*roots: Path) -> dict[Path, bytes]:
    """Every file under ``roots`` (which may not exist) with its bytes."""
    return {p: p.read_bytes() for root in roots if root.exists() for p in sorted(root.rglob("*")) if p.is_file()}


def run_cli(capsys: pytest.CaptureFixture, args: list[str]) -> tuple[int, str]:
    """``zstl ARGS`` in-process: the exit status and stderr (argparse's own exits included)."""
    try:
        rc = main([str(a) for a in args])
    except SystemExit as exc:
        rc = exc.code
    except Exception as exc:  # what a user would see as a traceback
        rc = f"a traceback ({exc.__class__.__name__}: {exc})"
    return rc, capsys.readouterr().err


def refused(capsys: pytest.CaptureFixture, args: list, *patterns: str, keep: tuple[Path, ...] = ()) -> str:
    """Run ``zstl ARGS``, expecting exit 2 and one ``error:`` line matching every pattern, with
    the files under ``keep`` unchanged; returns the error line."""
    before = snapshot(*keep)
    rc, err = run_cli(capsys, args)
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert rc == 2 and len(lines) == 1, f"exit {rc}, stderr:\n{err}"
    assert "Traceback" not in err
    for pattern in patterns:
        assert re.search(pattern, lines[0]), f"{pattern!r} not in {lines[0]!r}"
    assert snapshot(*keep) == before, "the previous outputs changed"
    return lines[0]


def split_args(params: Path, data: Path, root: Path) -> list:
    return ["split", "--params", params, "--data", data, "--out", root / "split", "--metrics", root / "split.json"]


@pytest.fixture
def previous(tiny_dataset: dict[str, Path], tmp_path: Path) -> dict[str, Path]:
    """A workspace holding the outputs of a good run: ``generated/``, ``split/`` and their metrics."""
    generated = copy_generated(tiny_dataset, tmp_path / "generated")
    shutil.copytree(tiny_dataset["split"], tmp_path / "split")
    (tmp_path / "split.json").write_text('{"good": true}\n')
    (tmp_path / "generate.json").write_text('{"good": true}\n')
    return {"params": tiny_dataset["params"], "generated": generated, "main": generated / keys.MAIN, "root": tmp_path}


def outputs(ws: dict[str, Path]) -> tuple[Path, ...]:
    return (ws["root"] / "split", ws["root"] / "split.json")


def write_yaml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ----- datasets: complete or absent --------------------------------------------------


def _kill_when(proc: subprocess.Popen, ready: Callable[[], bool], timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_generate_killed_after_6_shards_leaves_the_previous_datasets(previous, capsys):
    raw = tiny_params_dict()
    raw["world"].update(num_samples=30, shard_size=1, zs_instructions_samples=0, zs_layouts_samples=0, zs_values_samples=0, zs_val_samples=0)
    params = write_params(previous["root"] / "params-30.yaml", raw)
    out, metrics = previous["generated"], previous["root"] / "generate.json"
    before = snapshot(out, metrics)
    command = [sys.executable, "-m", "zstl.cli", "generate", "--params", str(params), "--out", str(out), "--metrics", str(metrics)]
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    _kill_when(proc, lambda: len(list(out.parent.glob(f".{out.name}.*/main/shard-*.parquet"))) >= 6)
    assert snapshot(out, metrics) == before
    (partial,) = out.parent.glob(f".{out.name}.*.partial")
    refused(capsys, split_args(previous["params"], partial / keys.MAIN, previous["root"]), "no manifest", keep=outputs(previous))
    assert run_cli(capsys, split_args(previous["params"], previous["main"], previous["root"]))[0] == 0


def test_generate_rerun_with_fewer_samples_replaces_the_folder(previous, capsys):
    raw = tiny_params_dict()
    raw["world"].update(num_samples=20, shard_size=8, zs_instructions_samples=0, zs_layouts_samples=0, zs_values_samples=0, zs_val_samples=0)
    params = write_params(previous["root"] / "params-20.yaml", raw)
    args = ["generate", "--params", params, "--out", previous["generated"], "--metrics", previous["root"] / "generate.json"]
    assert run_cli(capsys, args)[0] == 0
    assert sorted(p.name for p in previous["main"].iterdir()) == [f"shard-0000{i}.parquet" for i in range(3)]
    assert not (previous["generated"] / keys.ZS_INSTRUCTIONS).exists()
    assert run_cli(capsys, split_args(params, previous["main"], previous["root"]))[0] == 0
    assert json.loads((previous["root"] / "split.json").read_text())["total"] == 20


def test_a_shard_left_from_an_older_run_is_refused(previous, capsys):
    shutil.copy(previous["main"] / "shard-00001.parquet", previous["main"] / "shard-00007.parquet")
    refused(capsys, split_args(previous["params"], previous["main"], previous["root"]), r"extra shard-00007\.parquet", keep=outputs(previous))


def test_a_duplicated_shard_is_refused(previous, capsys):
    first = shard_table(previous["main"], 0)
    rewrite_shard(previous["main"], 1, first)  # registered in the manifest: only the ids are wrong
    sample = first.column(keys.SAMPLE_ID)[0].as_py()
    refused(capsys, split_args(previous["params"], previous["main"], previous["root"]), f"sample {sample}: the id is also in", keep=outputs(previous))


@pytest.mark.parametrize(
    "column, value, message",
    [
        (keys.SEGMENTS, [0.0, 1.0, 2.0], "segments has 3 values, which is not rows of 4"),
        (keys.FREE_CELLS, [1, 1, 1, 1, 1, 1], "free_cells has 6 values, which is not an n x n grid"),
        (keys.START, None, "start is null"),
    ],
    ids=["segments", "free_cells", "null-start"],
)
def test_a_variable_length_row_of_the_wrong_size_stops_split_and_training(previous, capsys, column, value, message):
    sample = shard_table(previous["main"], 1).column(keys.SAMPLE_ID)[2].as_py()
    shard = damage(previous["main"], column, 2, value, index=1)
    named = rf"{re.escape(str(shard))}: sample {sample}: {message}"
    refused(capsys, split_args(previous["params"], previous["main"], previous["root"]), named, keep=outputs(previous))
    if column == keys.FREE_CELLS:
        return  # the training stages do not read the free-cell grid
    train = previous["root"] / "split" / "train"
    sample = shard_table(train, 0).column(keys.SAMPLE_ID)[0].as_py()
    damage(train, column, 0, value)
    args = stage_args("train-embedding", previous["params"], previous["root"] / "split", previous["root"] / "emb", previous["root"] / "emb.csv")
    refused(capsys, args, f"sample {sample}: {message}")
    assert not (previous["root"] / "emb").exists()


def test_one_flipped_bit_in_a_shard_is_refused(previous, capsys):
    flip_bit(previous["main"] / "shard-00001.parquet")
    refused(capsys, split_args(previous["params"], previous["main"], previous["root"]), r"shard-00001\.parquet: SHA-256 .* differs from the manifest", keep=outputs(previous))


def evaluate_args(previous: dict, tiny_models: dict, metrics: Path, out: Path) -> list:
    """``zstl evaluate`` on the previous stages' outputs, its headline files in ``metrics`` and its predictions in ``out``."""
    split, generated = previous["root"] / "split", previous["generated"]
    args = ["evaluate", "--params", previous["params"], "--train", split / "train", "--val", split / "val", "--test", split / "test"]
    args += ["--zs-instructions", generated / "zs_instructions", "--zs-layouts", generated / "zs_layouts"]
    args += ["--zs-values", generated / "zs_values", "--zs-val", generated / "zs_val"]
    args += ["--trajectory", tiny_models["trajectory"], "--embedding", tiny_models["embedding"], "--out", out]
    return args + [arg for name, path in headline_files(metrics).items() for arg in (f"--{name.replace('_', '-')}", path)]


def test_nan_in_a_test_sample_is_refused_by_evaluate_and_metrics_stay(previous, tiny_models, capsys):
    root = previous["root"]
    sample = shard_table(root / "split" / "test").column(keys.SAMPLE_ID)[1].as_py()
    damage(root / "split" / "test", keys.START, 1, [0.0, float("nan"), 0.0])
    metrics, out = root / "metrics", root / "eval"
    metrics.mkdir()
    (metrics / "trajectory.json").write_text('{"good": true}\n')
    args = evaluate_args(previous, tiny_models, metrics, out)
    refused(capsys, args, f"sample {sample}: start is not finite", keep=(metrics,))
    assert not out.exists()


def test_a_failing_registration_changes_neither_metrics_nor_eval(previous, tiny_models, capsys, monkeypatch):
    from mlflow.exceptions import MlflowException

    from zstl.inference import registry

    root = previous["root"]
    metrics, out = root / "metrics", root / "eval"
    args = evaluate_args(previous, tiny_models, metrics, out)
    monkeypatch.setenv("DVC_EXP_NAME", "v1")  # MLflow reserves the alias v1: it is registered as exp-v1
    assert run_cli(capsys, args)[0] == 0
    assert (out / "summary.json").is_file() and (metrics / "trajectory.json").is_file()

    def refuse(*args, **kwargs):
        raise MlflowException("the registry is read-only")

    monkeypatch.setattr(registry, "register_planner", refuse)
    refused(capsys, args, r"registering the planner as zstl-planner@exp-v1 failed: the registry is read-only", keep=(metrics, out))


# ----- checkpoints ---------------------------------------------------------------------


SCENE = {"boxes": [[1.5, 0.0, 0.3, 0.3, 0.0]], "start": [0.0, 0.0, 0.0]}


def predict_args(model: Path, scene: Path, instruction: str = "go around the obstacle ahead") -> list:
    return ["predict", "--checkpoint", model, "--scene", scene, "--instruction", instruction]


def scene_file(tmp_path: Path, scene: dict) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    return path


@pytest.fixture
def model_copy(tiny_models, tmp_path) -> Path:
    """A copy of the tiny trajectory model directory."""
    return Path(shutil.copytree(tiny_models["trajectory"], tmp_path / "trajectory"))


def test_256_flipped_bytes_in_best_pt_are_refused(model_copy, tmp_path, capsys):
    best = model_copy / checkpoint.BEST
    data = bytearray(best.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 256] = bytes(b ^ 0xFF for b in data[len(data) // 2 : len(data) // 2 + 256])
    best.write_bytes(bytes(data))
    refused(capsys, predict_args(model_copy, scene_file(tmp_path, SCENE)), r"best\.pt does not match its SHA-256")


@pytest.mark.parametrize(
    "state, message",
    [(torch.zeros(4), "holds a Tensor, not a dict"), ({"kind": "trajectory", "model": {}}, "has no 'params'")],
    ids=["bare-tensor", "no-params"],
)
def test_a_pt_that_is_not_a_checkpoint_is_refused(model_copy, tmp_path, capsys, state, message):
    checkpoint.save(model_copy / checkpoint.BEST, state)
    refused(capsys, predict_args(model_copy, scene_file(tmp_path, SCENE)), rf"best\.pt is not a zstl checkpoint: it {message}")
    torch.save(state, model_copy / checkpoint.BEST)  # written without zstl: no hash file to match
    checkpoint.digest_path(model_copy / checkpoint.BEST).unlink()
    refused(capsys, predict_args(model_copy, scene_file(tmp_path, SCENE)), r"best\.pt has no SHA-256 file")


def test_a_checkpoint_with_nan_weights_is_refused_although_its_hash_is_valid(model_copy, tmp_path, capsys):
    best = model_copy / checkpoint.BEST
    state = checkpoint.load(best)
    name = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][name] = torch.full_like(state["model"][name], float("nan"))
    checkpoint.save(best, state)  # saved through zstl: the SHA-256 matches
    refused(capsys, predict_args(model_copy, scene_file(tmp_path, SCENE)), r"best\.pt holds non-finite weights", re.escape(name))


class _Exploit:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (str(self.marker),))


def test_a_malicious_pickle_is_refused_without_the_unsafe_advice(model_copy, tmp_path, capsys):
    marker = tmp_path / "the-pickle-ran"
    checkpoint.save(model_copy / checkpoint.BEST, {"kind": "trajectory", "params": "{}", "model": {}, "x": _Exploit(marker)})
    line = refused(
        capsys,
        predict_args(model_copy, scene_file(tmp_path, SCENE)),
        r"best\.pt is not a zstl checkpoint",
        r"must not be loaded with weights_only turned off",
    )
    assert "Weights only load failed" not in line and "re-running" not in line.lower()
    assert not marker.exists()


# ----- params (the config loader and `zstl check-params`) --------------------------------


@pytest.mark.parametrize(
    "section, key, value",
    [("world", "horizon", 30), ("lidar", "num_rays", 180), ("camera", "image_size", 64)],
    ids=["world.horizon", "lidar.num_rays", "camera.image_size"],
)
def test_values_fixed_by_the_dataset_schema_are_refused(previous, capsys, section, key, value):
    raw = tiny_params_dict()
    (raw["world"]["camera"] if section == "camera" else raw[section])[key] = value
    params = write_params(previous["root"] / "bad.yaml", raw)
    args = ["generate", "--params", params, "--out", previous["generated"], "--metrics", previous["root"] / "generate.json"]
    refused(capsys, args, key, keep=(previous["generated"], previous["root"] / "generate.json"))


def _params_text(drop: str | None = None) -> str:
    raw = tiny_params_dict()
    raw.pop(drop, None)
    return yaml.safe_dump(raw)


@pytest.mark.parametrize("text, pattern", [(_params_text(drop="world"), r"\bworld\b"), ("", r"params|empty")], ids=["no-world-section", "empty-file"])
def test_a_missing_section_or_an_empty_file_is_refused(previous, capsys, text, pattern):
    params = write_yaml(previous["root"] / "bad.yaml", text)
    refused(capsys, split_args(params, previous["main"], previous["root"]), pattern, keep=outputs(previous))


def test_a_duplicate_yaml_key_is_refused(previous, capsys):
    params = write_yaml(previous["root"] / "bad.yaml", _params_text() + "w_coll: 3.0\n")
    refused(capsys, split_args(params, previous["main"], previous["root"]), r"(?i)duplicate", "w_coll", keep=outputs(previous))


def test_check_params_refuses_a_key_no_stage_reads(tmp_path, capsys):
    """What ``dvc exp run -S +new_key=3`` writes into params.yaml."""
    params = write_yaml(tmp_path / "params.yaml", _params_text() + "new_key: 3\n")
    refused(capsys, ["check-params", "--params", params], "new_key")
    assert run_cli(capsys, ["check-params", "--params", write_yaml(tmp_path / "ok.yaml", _params_text())])[0] == 0


# ----- zstl predict ----------------------------------------------------------------------


def test_a_5000_character_instruction_is_refused(tiny_models, tmp_path, capsys):
    refused(capsys, predict_args(tiny_models["trajectory"], scene_file(tmp_path, SCENE), "a" * 5000), r"(?i)character")


def test_an_emoji_only_instruction_is_refused_as_all_unknown_tokens(tiny_models, tmp_path, capsys):
    refused(capsys, predict_args(tiny_models["trajectory"], scene_file(tmp_path, SCENE), "\U0001f916\U0001f697\U0001f6a7"), r"(?i)unknown")


def test_more_primitives_than_the_cap_are_refused(tiny_models, tmp_path, capsys):
    # 600, over the default cap of 500: the 10,000 would take ~40 s and ~7 GB without a cap
    boxes = [[-3.5 + 0.01 * (i % 700), 3.5, 0.004, 0.004, 0.0] for i in range(600)]
    scene = scene_file(tmp_path, {**SCENE, "boxes": boxes})
    refused(capsys, predict_args(tiny_models["trajectory"], scene), "500", r"predict\.max_primitives")


def test_an_approach_pose_outside_the_arena_is_refused(tiny_models, tmp_path, capsys):
    scene = scene_file(tmp_path, {**SCENE, "approach": [[50.0, 50.0, 0.0]]})
    refused(capsys, predict_args(tiny_models["trajectory"], scene), r"approach", r"arena")


def test_scene_errors_are_reported_before_the_model_loads(tiny_models, tmp_path, capsys, monkeypatch):
    """Only the checkpoint's params are read (the arena, the robot, the limits); the model is never built."""

    def build_model(*args: object) -> None:
        raise AssertionError("the model was built before the scene was checked")

    monkeypatch.setattr("zstl.inference.predict.model_from", build_model)
    scene = scene_file(tmp_path, {**SCENE, "approach": [[50.0, 50.0, 0.0]]})
    refused(capsys, predict_args(tiny_models["trajectory"], scene), r"approach.*arena")


# ----- MLflow ------------------------------------------------------------------------------


def _running_runs(db: Path) -> int:
    try:
        with sqlite3.connect(db) as connection:
            return connection.execute("SELECT COUNT(*) FROM runs WHERE status = 'RUNNING'").fetchone()[0]
    except sqlite3.Error:  # not created yet
        return 0


def test_a_run_killed_during_training_is_marked_killed_when_the_stage_restarts(tiny_dataset, tmp_path, monkeypatch, capsys):
    raw = tiny_train_params(embedding={"epochs": 1})
    raw["split"].update(train=0.25, val=0.07, test=0.68)  # 8 train and 2 val samples: a quick epoch
    params = write_params(tmp_path / "params.yaml", raw)
    assert run_cli(capsys, split_args(params, tiny_dataset["generated"] / keys.MAIN, tmp_path))[0] == 0
    db = tmp_path / "mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{db}")
    args = stage_args("train-embedding", params, tmp_path / "split", tmp_path / "embedding", tmp_path / "embedding.csv")
    proc = subprocess.Popen([sys.executable, "-m", "zstl.cli", *args], stderr=subprocess.PIPE, text=True)
    _kill_when(proc, lambda: _running_runs(db) == 2)  # the stage run and its pipeline run, in its first epoch
    client = MlflowClient(tracking_uri=f"sqlite:///{db}")
    experiment = client.get_experiment_by_name("zstl").experiment_id
    killed = client.search_runs([experiment])
    assert sorted(r.data.tags["stage"] for r in killed) == ["pipeline", "train-embedding"]
    assert {r.info.status for r in killed} == {"RUNNING"}
    assert run_cli(capsys, args)[0] == 0
    statuses = {r.info.run_id: r.info.status for r in client.search_runs([experiment])}
    assert [statuses.pop(r.info.run_id) for r in killed] == ["KILLED", "KILLED"]
    assert list(statuses.values()) == ["FINISHED", "FINISHED"]


# ----- bounds, the system and concurrent writers -------------------------------------------


def generate_args(params: Path, ws: dict[str, Path]) -> list:
    return ["generate", "--params", params, "--out", ws["generated"], "--metrics", ws["root"] / "generate.json"]


def generate_outputs(ws: dict[str, Path]) -> tuple[Path, ...]:
    return (ws["generated"], ws["root"] / "generate.json")


@pytest.fixture
def full_disk(monkeypatch: pytest.MonkeyPatch) -> Callable[[int], None]:
    """``full_disk(n)``: every file write fails with ENOSPC once ``n`` more bytes have been written."""

    def fill_after(budget: int) -> None:
        written = [0]
        real = atomic._write_fd

        def write(fd: int, data: bytes) -> None:
            written[0] += len(data)
            if written[0] > budget:
                os.close(fd)
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real(fd, data)

        monkeypatch.setattr(atomic, "_write_fd", write)

    return fill_after


def no_leftovers(directory: Path) -> None:
    """No temporary sibling, and every checkpoint with its hash file and the other way round."""
    assert not [p for p in directory.rglob("*") if p.name.endswith((".tmp", ".partial", ".old"))]
    for digest in directory.rglob("*.sha256"):
        assert digest.with_name(digest.name.removesuffix(".sha256")).is_file(), f"{digest} without its file"


@pytest.mark.parametrize("budget", [0, 200_000], ids=["at-once", "after-a-shard"])
def test_a_full_disk_during_generate_leaves_the_previous_datasets(previous, capsys, full_disk, budget):
    raw = tiny_params_dict()
    raw["world"].update(num_samples=20, shard_size=4, zs_instructions_samples=0, zs_layouts_samples=0, zs_values_samples=0, zs_val_samples=0)
    params = write_params(previous["root"] / "p.yaml", raw)
    full_disk(budget)
    refused(capsys, generate_args(params, previous), r"cannot write .*shard-\d+\.parquet: No space left on device", keep=generate_outputs(previous))
    no_leftovers(previous["root"])


def test_a_full_disk_during_split_leaves_the_previous_splits(previous, capsys, full_disk):
    full_disk(100_000)
    refused(capsys, split_args(previous["params"], previous["main"], previous["root"]), "No space left on device", keep=outputs(previous))
    no_leftovers(previous["root"])


@pytest.mark.parametrize("budget", [1_000, 10_000_000], ids=["first-save", "later-save"])
def test_a_full_disk_during_training_leaves_no_hash_file_without_its_checkpoint(tiny_dataset, tmp_path, capsys, full_disk, budget):
    params = write_params(tmp_path / "p.yaml", tiny_train_params())
    out = tmp_path / "embedding"
    full_disk(budget)
    refused(capsys, stage_args("train-embedding", params, tiny_dataset["split"], out, tmp_path / "e.csv"), "No space left on device")
    no_leftovers(tmp_path)


def test_a_non_utf8_byte_in_params_is_refused_by_its_offset(previous, capsys):
    params = previous["root"] / "bad.yaml"
    params.write_bytes(_params_text().encode() + b"# caf\xe9\n")
    refused(capsys, split_args(params, previous["main"], previous["root"]), r"not UTF-8 text: byte 0xe9 at offset \d+", keep=outputs(previous))


def test_a_params_file_without_end_is_refused_after_its_cap(previous, capsys):
    refused(capsys, split_args(Path("/dev/zero"), previous["main"], previous["root"]), r"larger than 1 MiB", keep=outputs(previous))


def test_a_non_utf8_byte_in_a_hash_file_is_refused(model_copy, tmp_path, capsys):
    checkpoint.digest_path(model_copy / checkpoint.BEST).write_bytes(b"\xff\xfe  best.pt\n")
    refused(capsys, predict_args(model_copy, scene_file(tmp_path, SCENE)), r"SHA-256 file .*best\.pt\.sha256 is not UTF-8 text")


def test_a_split_that_leaves_val_and_test_empty_is_refused(previous, capsys):
    raw = tiny_params_dict()
    raw["split"] = {"train": 1.0, "val": 0.0, "test": 0.0}
    params = write_params(previous["root"] / "p.yaml", raw)
    refused(capsys, split_args(params, previous["main"], previous["root"]), r"split: val, test would hold no sample", keep=outputs(previous))


@pytest.mark.parametrize(
    "section, key, value, pattern",
    [
        (None, "seed", 2**64, r"seed must be in \[0, 2147483647\]"),
        ("world", "num_samples", 10**9, r"world\.num_samples must be in \[1, 1000000\]"),
        ("world", "shard_size", 10**6, r"world\.shard_size must be in"),
        ("trajectory", "batch_size", 10**6, r"trajectory\.batch_size must be in"),
    ],
    ids=["seed-2^64", "num_samples-1e9", "shard_size-1e6", "batch_size-1e6"],
)
def test_sizes_and_seeds_out_of_bounds_are_refused_before_work_starts(previous, capsys, section, key, value, pattern):
    raw = tiny_params_dict()
    (raw[section] if section else raw)[key] = value
    params = write_params(previous["root"] / "p.yaml", raw)
    refused(capsys, generate_args(params, previous), pattern, keep=generate_outputs(previous))


def test_generate_refuses_what_the_disk_cannot_hold(previous, capsys, monkeypatch):
    from zstl.data import generation

    monkeypatch.setattr(generation.shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10**9, 10**9 - 10**6, 10**6))
    refused(capsys, generate_args(previous["params"], previous), r"need about .* GB of disk, and .* has 0\.0 GB free", keep=generate_outputs(previous))


def test_a_manifest_that_counts_more_samples_than_its_shards_is_refused(previous, capsys):
    manifest_file = previous["generated"] / "meta" / "info.json"
    manifest = json.loads(manifest_file.read_text())
    manifest["datasets"][keys.MAIN]["samples"] += 10
    manifest_file.write_text(json.dumps(manifest))
    refused(capsys, split_args(previous["params"], previous["main"], previous["root"]), r"says \d+ samples, but its shards hold \d+ rows", keep=outputs(previous))


def test_vision_weights_that_are_not_a_torch_file_are_refused(tiny_dataset, tmp_path, capsys):
    weights = tmp_path / "passwd"
    weights.write_text("root:x:0:0:root:/root:/bin/bash\n")
    params = write_params(tmp_path / "p.yaml", tiny_train_params(vision={"weights": str(weights)}))
    line = refused(capsys, stage_args("train-embedding", params, tiny_dataset["split"], tmp_path / "m", tmp_path / "e.csv"), r"vision\.weights .*passwd: it is not a torch file")
    assert "weights_only" not in line


def test_a_second_writer_of_an_output_is_refused(previous, capsys):
    with atomic.output_lock(previous["generated"]):
        refused(capsys, generate_args(previous["params"], previous), r"another zstl process \(pid \d+\) is writing .*generated", keep=generate_outputs(previous))
    with atomic.output_lock(previous["root"] / "embedding"):
        args = stage_args("train-embedding", write_params(previous["root"] / "p.yaml", tiny_train_params()), previous["root"] / "split", previous["root"] / "embedding", previous["root"] / "e.csv")
        refused(capsys, args, r"another zstl process .* is writing .*embedding")


def test_outputs_follow_the_umask(previous, capsys):
    old = os.umask(0o077)
    try:
        assert run_cli(capsys, split_args(previous["params"], previous["main"], previous["root"]))[0] == 0
    finally:
        os.umask(old)
    split = previous["root"] / "split"
    assert split.stat().st_mode & 0o777 == 0o700
    assert {p.stat().st_mode & 0o777 for p in split.rglob("*") if p.is_file()} == {0o600}
    assert (previous["root"] / "split.json").stat().st_mode & 0o777 == 0o600


def test_tracking_outside_a_repository_says_where_it_writes(tmp_path, monkeypatch, capsys):
    from zstl import tracking

    for name in ("MLFLOW_TRACKING_URI", "DVC_ROOT"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    with tracking.start_run("plot", {"x": 1}, system_metrics_s=0):
        pass
    err = capsys.readouterr().err
    assert f"the MLflow runs go to {tmp_path.resolve() / 'mlflow.db'}" in err and (tmp_path / "mlflow.db").is_file()
