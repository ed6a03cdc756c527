"""``zstl.plan``: the plan ``zstl predict`` prints, for a scene dict or file, the checkpoint loaded once."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

import zstl
from eval_fixtures import tiny_models  # noqa: F401  (fixture)
from scene_fixtures import SCENE
from zstl.models import checkpoint
from zstl.inference import predict
from zstl.cli import main

INSTRUCTION = "take the next left"


def _cli(capsys: pytest.CaptureFixture, model: Path, scene: Path, *args: str) -> tuple[int, str, str]:
    rc = main(["predict", "--checkpoint", str(model), "--scene", str(scene), "--instruction", INSTRUCTION, *args])
    out, err = capsys.readouterr()
    return rc, out, err


def _scene_file(tmp_path: Path, scene: dict[str, Any]) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    return path


@pytest.fixture
def model_builds(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the models built (``checkpoint.model_from`` calls in ``zstl.inference.predict``), from an empty cache."""
    builds: list[int] = []
    real = predict.model_from

    def counted(*args: Any, **kwargs: Any) -> torch.nn.Module:
        builds.append(1)
        return real(*args, **kwargs)

    predict._loaded_planner.cache_clear()
    monkeypatch.setattr(predict, "model_from", counted)
    yield builds
    predict._loaded_planner.cache_clear()


@pytest.mark.parametrize(("safety", "flag"), [(None, ()), (True, ("--safety", "on")), (False, ("--safety", "off"))])
def test_plan_gives_what_zstl_predict_prints(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, safety: bool | None, flag: tuple
) -> None:
    path = _scene_file(tmp_path, SCENE)
    rc, out, err = _cli(capsys, tiny_models["trajectory"], path, *flag)
    assert rc == 0, err
    printed = json.loads(out)
    from_file = zstl.plan(str(path), INSTRUCTION, checkpoint=tiny_models["trajectory"], safety=safety)
    assert from_file == printed
    from_dict = zstl.plan(SCENE, INSTRUCTION, checkpoint=tiny_models["trajectory"], safety=safety)
    assert from_dict == {**printed, "source": "scene"}
    assert json.loads(json.dumps(from_dict, allow_nan=False)) == from_dict  # plain JSON values


def test_the_checkpoint_is_loaded_once_until_it_is_retrained(tiny_models: dict, tmp_path: Path, model_builds: list) -> None:
    model = tmp_path / "model"
    state = checkpoint.load(tiny_models["trajectory"] / checkpoint.BEST)
    checkpoint.save(model / checkpoint.BEST, state)
    first = zstl.plan(SCENE, INSTRUCTION, checkpoint=model)
    assert zstl.plan(SCENE, INSTRUCTION, checkpoint=model / checkpoint.BEST) == first  # the same file
    assert zstl.plan(SCENE, "turn around", checkpoint=model)["instruction"] == "turn around"
    assert len(model_builds) == 1
    retrained = {name: value * 1.5 if value.is_floating_point() else value for name, value in state["model"].items()}
    checkpoint.save(model / checkpoint.BEST, {**state, "model": retrained})
    assert zstl.plan(SCENE, INSTRUCTION, checkpoint=model)["mu"] != first["mu"]
    assert len(model_builds) == 2


def test_a_changed_checkpoint_is_refused_as_zstl_predict_refuses_it(tiny_models: dict, tmp_path: Path, model_builds: list) -> None:
    model = tmp_path / "model"
    checkpoint.save(model / checkpoint.BEST, checkpoint.load(tiny_models["trajectory"] / checkpoint.BEST))
    zstl.plan(SCENE, INSTRUCTION, checkpoint=model)
    (model / checkpoint.BEST).write_bytes((model / checkpoint.BEST).read_bytes() + b"\0")
    with pytest.raises(zstl.errors.CheckpointError, match="does not match its SHA-256"):
        zstl.plan(SCENE, INSTRUCTION, checkpoint=model)


BAD_SCENES = [
    ({**SCENE, "start": [1.5, 0.0, 0.0]}, "inside an obstacle"),
    ({**SCENE, "approach": [[50.0, 50.0, 0.0]]}, "approach"),
    ({**SCENE, "door": [0, 0]}, "unknown field"),
    ({k: v for k, v in SCENE.items() if k != "start"}, "'start'"),
    ({**SCENE, "circles": [[1.0, 1.0]]}, "circles"),
    ({**SCENE, "boxes": [[-3.5 + 0.01 * i, 3.5, 0.004, 0.004, 0.0] for i in range(600)]}, "max_primitives"),
    ({**SCENE, "arena_size": 500}, "arena_size"),
]


@pytest.mark.parametrize(("scene", "problem"), BAD_SCENES)
def test_a_bad_scene_is_refused_with_the_message_of_zstl_predict(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, model_builds: list, scene: dict, problem: str
) -> None:
    """A dict is checked as a file is, named "scene" where the CLI names the file; no model is built."""
    path = _scene_file(tmp_path, scene)
    rc, _, err = _cli(capsys, tiny_models["trajectory"], path)
    assert rc == 2 and problem in err
    with pytest.raises(zstl.UserError) as from_file:
        zstl.plan(path, INSTRUCTION, checkpoint=tiny_models["trajectory"])
    assert err == f"error: {from_file.value}\n"
    with pytest.raises(zstl.UserError) as from_dict:
        zstl.plan(scene, INSTRUCTION, checkpoint=tiny_models["trajectory"])
    assert str(from_dict.value) == str(from_file.value).replace(str(path), "scene")
    assert model_builds == []


def test_bad_instructions_and_checkpoints_are_refused_with_the_message_of_zstl_predict(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path
) -> None:
    path = _scene_file(tmp_path, SCENE)
    cases = [
        (tiny_models["trajectory"], "\U0001f916"),
        (tiny_models["trajectory"], " "),
        (tiny_models["future"], INSTRUCTION),
        (tiny_models["embedding"], INSTRUCTION),
        (tmp_path / "no_model", INSTRUCTION),
    ]
    for model, instruction in cases:
        rc = main(["predict", "--checkpoint", str(model), "--scene", str(path), "--instruction", instruction])
        err = capsys.readouterr().err
        with pytest.raises(zstl.UserError) as refused:
            zstl.plan(path, instruction, checkpoint=model)
        assert rc == 2 and err == f"error: {refused.value}\n"


def test_a_scene_of_another_type_is_a_type_error(tiny_models: dict) -> None:
    with pytest.raises(TypeError, match="scene must be a dict or the path"):
        zstl.plan(json.dumps(SCENE).encode(), INSTRUCTION, checkpoint=tiny_models["trajectory"])
    with pytest.raises(TypeError, match="instruction must be a str"):
        zstl.plan(SCENE, None, checkpoint=tiny_models["trajectory"])


def test_import_zstl_loads_neither_torch_nor_mlflow() -> None:
    code = "import sys, zstl; zstl.plan, zstl.UserError; print(sorted({'torch', 'mlflow', 'numpy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
