"""``zstl predict``: a plan for a generated scene or a scene file, and one clear error line for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import tiny_models  # noqa: F401  (fixture)
from zstl import keys
from zstl.cli import main
from zstl.config import load_params
from zstl.data import load, scene_at
from zstl.policy import sense
from zstl.predict import read_scene_file
from zstl.sim.scene_json import scene_from_dict, scene_to_dict

SCENE = {
    "walls": [[0.0, -3.0, 4.0, 0.5, 0.0]],
    "boxes": [[1.5, 0.0, 0.3, 0.3, 0.0]],
    "circles": [[-1.0, 2.0, 0.4]],
    "start": [0.0, 0.0, 0.0],
    "approach": [[-0.5, 0.0, 0.0], [-0.25, 0.0, 0.0]],
}


def _predict(
    capsys: pytest.CaptureFixture, checkpoint: Path, *args: str, instruction: str = "go around the obstacle ahead"
) -> tuple[int, str, str]:
    rc = main(["predict", "--checkpoint", str(checkpoint), "--instruction", instruction, *args])
    out, err = capsys.readouterr()
    return rc, out, err


def _scene_file(tmp_path: Path, content: object) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def _check_plan(result: dict) -> None:
    assert np.asarray(result["mu"]).shape == np.asarray(result["commands"]).shape == (keys.HORIZON, 3)
    assert {"filtered", "candidates_clear", "fallback"} <= set(result)
    assert np.asarray(result["sigma"]).shape == (keys.HORIZON, 3) and np.all(np.asarray(result["sigma"]) > 0)
    assert np.asarray(result["poses"]).shape == (keys.HORIZON + 1, 3)
    assert isinstance(result["collision_free"], bool)


def test_predict_on_a_generated_scene(
    capsys: pytest.CaptureFixture, tiny_models: dict, tiny_dataset: dict, tmp_path: Path
) -> None:
    data = tiny_dataset["generated"] / keys.ZS_LAYOUTS
    sample = str(load(data, columns=[keys.SAMPLE_ID])[keys.SAMPLE_ID][3])
    png = tmp_path / "plan.png"
    rc, out, err = _predict(
        capsys, tiny_models["trajectory"], "--data", str(data), "--sample-id", sample, "--png", str(png)
    )
    assert rc == 0, err
    result = json.loads(out)
    _check_plan(result)
    assert result["source"].endswith(sample)
    assert np.allclose(result["poses"][0], load(data, columns=[keys.START])[keys.START][3], atol=1e-4)
    assert png.read_bytes().startswith(b"\x89PNG") and png.stat().st_size > 5000


def test_predict_on_a_scene_file(capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path) -> None:
    rc, out, err = _predict(
        capsys,
        tiny_models["trajectory"],
        "--scene",
        str(_scene_file(tmp_path, SCENE)),
        instruction="take the next left",
    )
    assert rc == 0, err
    _check_plan(json.loads(out))


def test_a_dataset_scene_round_trips_through_the_json_schema(tiny_dataset: dict, tmp_path: Path) -> None:
    params = load_params(tiny_dataset["params"])
    data = load(tiny_dataset["generated"] / keys.ZS_INSTRUCTIONS)
    i = 8  # follow_corridor: walls on both sides
    scene = scene_at(data, i, params.data.arena_size)
    path = _scene_file(
        tmp_path,
        {
            **scene_to_dict(scene),
            "start": data[keys.START][i].tolist(),
            "approach": data[keys.APPROACH_POSES][i][:-1].tolist(),
        },
    )
    parsed, start, approach = read_scene_file(path, params.data.arena_size, params.data.robot_radius, params.predict.max_primitives)
    depth, scans = sense(parsed, approach, params.data.camera, params.lidar)
    assert np.abs(depth - data[keys.DEPTH][i]).max() < 1e-5
    assert np.abs(scans - data[keys.LIDAR_HISTORY][i]).max() < 1e-4
    assert scene_to_dict(scene_from_dict(scene_to_dict(scene), 8.0)) == scene_to_dict(scene)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('{"start": [0, 0, 0], "boxes": [[1, 2, 0.3', "is not valid JSON"),
        ([1, 2, 3], "must be a JSON object"),
        ({**SCENE, "obstacles": []}, "unknown field(s) obstacles"),
        ({"boxes": []}, "'start'"),
        ({**SCENE, "boxes": [[1.5, 0.0, 0.3, 0.3]]}, "boxes[0] must be 5 finite numbers"),
        ({**SCENE, "circles": [[1.0, 1.0, "big"]]}, "circles[0] must be 3 finite numbers"),
        ({**SCENE, "circles": [[1.0, 1.0, -0.2]]}, "radius r must be > 0"),
        ({**SCENE, "start": [0.0, 0.0]}, "start[0] must be 3 finite numbers"),
        ({**SCENE, "start": [1.5, 0.0, 0.0]}, "inside an obstacle or closer to one than the robot radius"),
        ({**SCENE, "start": [1.1, 0.0, 0.0]}, "clearance 0.100 m"),
        ({**SCENE, "start": [9.0, 0.0, 0.0]}, "outside the 8 m arena"),
        ({**SCENE, "approach": [[0, 0, 0]] * 51}, "approach has 51 poses"),
        ({**SCENE, "approach": [[50.0, 50.0, 0.0]]}, "approach[0] (50.000, 50.000) lies outside the 8 m arena"),
        ({**SCENE, "circles": [[3.0, 3.0, 0.01]] * 499}, "the scene has 501 primitives; predict.max_primitives allows 500"),
    ],
)
def test_bad_scene_files_get_one_clear_error(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, content: object, message: str
) -> None:
    rc, out, err = _predict(capsys, tiny_models["trajectory"], "--scene", str(_scene_file(tmp_path, content)))
    assert rc == 2 and out == ""
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("instruction", "message"),
    [
        ("   ", "the instruction is empty"),
        (" ".join(["go"] * 31), "has 31 words; the word limit is 30"),
        (" ".join(["antidisestablishmentarianism"] * 5), "the model's token limit text.max_length is 32"),
        ("a" * 5000, "has 5000 characters; predict.max_instruction_chars allows 300"),
        ("\U0001f916 \U0001f449 \U0001f6aa", "is unknown to the text model"),
    ],
)
def test_bad_instructions_are_refused(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, instruction: str, message: str
) -> None:
    rc, _, err = _predict(
        capsys, tiny_models["trajectory"], "--scene", str(_scene_file(tmp_path, SCENE)), instruction=instruction
    )
    assert rc == 2 and message in err and "Traceback" not in err


def test_bad_sources_are_refused(
    capsys: pytest.CaptureFixture, tiny_models: dict, tiny_dataset: dict, tmp_path: Path
) -> None:
    scene = str(_scene_file(tmp_path, SCENE))
    data = str(tiny_dataset["generated"] / keys.ZS_LAYOUTS)
    cases = [
        ((), "give either --scene FILE or --data DIR"),
        (("--scene", scene, "--data", data), "give either --scene FILE or --data DIR"),
        (("--data", data), "--data needs --sample-id"),
        (("--data", data, "--sample-id", "nope"), "sample id 'nope' is not in"),
        (("--scene", str(tmp_path / "missing.json")), "scene file not found"),
    ]
    for args, message in cases:
        rc, _, err = _predict(capsys, tiny_models["trajectory"], *args)
        assert rc == 2 and message in err, (args, err)
    rc, _, err = _predict(capsys, tmp_path / "no_model", "--scene", scene)
    assert rc == 2 and "checkpoint not found" in err
    rc, _, err = _predict(capsys, tiny_models["embedding"], "--scene", scene)
    assert rc == 2 and "expected 'trajectory'" in err
    rc, _, err = _predict(capsys, tiny_models["future"], "--scene", scene)
    assert rc == 2 and "lidar.context=future" in err


def test_bad_input_is_found_before_the_model_is_built(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def build_model(*args: object) -> None:
        raise AssertionError("the model was built before the input was checked")

    monkeypatch.setattr("zstl.predict.model_from", build_model)
    scene = {**SCENE, "start": [1.5, 0.0, 0.0]}
    rc, _, err = _predict(capsys, tiny_models["trajectory"], "--scene", str(_scene_file(tmp_path, scene)))
    assert rc == 2 and "inside an obstacle" in err
    rc, _, err = _predict(capsys, tiny_models["trajectory"], "--scene", str(_scene_file(tmp_path, SCENE)), instruction="\U0001f916")
    assert rc == 2 and "unknown to the text model" in err


WALL_AHEAD = {"walls": [[0.75, 0.0, 0.05, 2.0, 0.0]], "start": [0.0, 0.0, 0.0]}  # its face 0.7 m ahead


def test_the_safety_filter_screens_the_plan(capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path) -> None:
    """An untrained model plans anything; through the filter, what is executed never meets the wall."""
    scene = str(_scene_file(tmp_path, WALL_AHEAD))
    png = tmp_path / "safe.png"
    rc, out, err = _predict(capsys, tiny_models["trajectory"], "--scene", scene, "--safety", "on", "--png", str(png))
    assert rc == 0, err
    on = json.loads(out)
    _check_plan(on)
    assert on["collision_free"] and 0 <= on["candidates_clear"] <= 32
    assert png.read_bytes().startswith(b"\x89PNG")
    rc, out, err = _predict(capsys, tiny_models["trajectory"], "--scene", scene, "--safety", "off")
    off = json.loads(out)
    assert rc == 0 and off["mu"] == on["mu"] and off["commands"] == np.clip(off["mu"], -1, 1).tolist()
    assert not off["filtered"] and off["candidates_clear"] == 0 and not off["fallback"]
    assert on["filtered"] == (on["commands"] != off["commands"])
