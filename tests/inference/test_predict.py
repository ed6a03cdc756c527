"""``zstl predict``: a plan for a generated scene or a scene file, and one clear error line for bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch

from eval_fixtures import tiny_models  # noqa: F401  (fixture)
from scene_fixtures import SCENE
from test_faults import refused
from zstl.models import checkpoint
from zstl.schema import keys
from zstl.inference import predict, scene_input
from zstl.cli import main
from zstl.config import LidarConfig, Params, TextConfig, TrajectoryConfig, load_params
from zstl.data.reader import load
from zstl.sim.stored import scene_at
from zstl.sim.execution import Plan
from zstl.sim.kinematics import rollout
from zstl.models import build_trajectory_model
from zstl.inference.policy import Observation, sense
from zstl.inference.predict import scene_sample
from zstl.inference.scene_input import read_scene_file
from zstl.sim.geometry import SceneBatch
from zstl.training.objectives import build_trajectory_objective
from zstl.sim.scene_json import scene_from_dict, scene_to_dict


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


def _executed(result: dict) -> list:
    """What the robot executes of a printed plan without the filter: mu clamped, zero from its end on."""
    commands = np.clip(result["mu"], -1, 1)
    commands[result["plan_steps"] :] = 0.0
    return commands.tolist()


def _check_plan(result: dict) -> None:
    assert np.asarray(result["mu"]).shape == np.asarray(result["commands"]).shape == (keys.HORIZON, 3)
    assert {"filtered", "candidates_clear", "fallback"} <= set(result)
    assert np.asarray(result["sigma"]).shape == (keys.HORIZON, 3) and np.all(np.asarray(result["sigma"]) > 0)
    assert np.asarray(result["poses"]).shape == (keys.HORIZON + 1, 3)
    assert isinstance(result["collision_free"], bool)
    assert 0 <= result["stop_step"] <= result["plan_steps"] <= keys.HORIZON and isinstance(result["stopped"], bool)
    assert result["final_pose"] == result["poses"][-1]
    assert np.all(np.asarray(result["commands"])[result["plan_steps"] :] == 0.0)  # nothing after the plan's end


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
    scene = scene_at(data, i, params.world.arena_size)
    path = _scene_file(
        tmp_path,
        {
            **scene_to_dict(scene),
            "start": data[keys.START][i].tolist(),
            "approach": data[keys.APPROACH_POSES][i][:-1].tolist(),
        },
    )
    parsed, start, approach = read_scene_file(path, params.world.arena_size, params.world.robot_radius, params.predict.max_primitives)
    depth, scans = sense(parsed, approach, params.world.camera, params.lidar)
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

    monkeypatch.setattr("zstl.inference.predict.model_from", build_model)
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
    assert rc == 0 and off["mu"] == on["mu"] and off["commands"] == _executed(off)
    assert not off["filtered"] and off["candidates_clear"] == 0 and not off["fallback"]
    assert on["filtered"] == (on["commands"] != off["commands"])


def _turn_left_batch(sample: dict, fmap: torch.Tensor, b: int) -> dict:
    """``b`` copies of one scene's observation with the expert's 10 steps of "turn left 90 degrees"."""
    actions, mask = torch.zeros(b, keys.HORIZON, 3), torch.zeros(b, keys.HORIZON)
    actions[:, :10, 2], mask[:, :10] = 1.0, 1.0  # 10 steps at pi/2 rad/s: 90 degrees
    start = torch.zeros(b, 3)
    empty = [np.zeros((0, 4))] * b
    return {
        "instruction": ["turn left 90 degrees"] * b,
        "depth_features": fmap.expand(b, -1, -1, -1),
        "lidar": torch.as_tensor(sample["lidar"], dtype=torch.float32).expand(b, -1, -1),
        "actions": actions,
        "mask": mask,
        "start": start,
        "expert_poses": rollout(actions, start, dt=0.1, v_max=1.0, w_max=math.pi / 2, mask=mask),
        "scene": SceneBatch.from_arrays(empty, [np.zeros((0, 5))] * b, [np.zeros((0, 3))] * b),
        "group": torch.zeros(b, dtype=torch.long),
    }


@pytest.mark.parametrize("stopping", [{"supervise_padding": True, "stop_head": False}, {"stop_head": True}])
def test_a_tiny_model_trained_to_turn_left_90_degrees_stops_on_time_in_predict(
    capsys: pytest.CaptureFixture, tmp_path: Path, stopping: dict
) -> None:
    """Seeded, seconds of training with the project's objective; ``zstl predict``, given no length,
    stops turning within 2 steps of the expert's end (step 10) and ends facing 90 degrees left."""
    torch.manual_seed(0)
    params = Params(
        w_coll=0.0,
        w_pose=0.0,
        w_stop=1.0,
        text=TextConfig(model="tiny-random-bert"),
        lidar=LidarConfig(channels=4),
        trajectory=TrajectoryConfig(
            dim=32, heads=2, layers=2, ffn_dim=64, dropout=0.0, text_pathway="adapter", text_tokens=2, film=True,
            contrastive_pairs={}, freeze_vision=True, nll_beta=0.5, numeral_tokens=0, text_noise=0.0, modes=1, **stopping,
        ),
    )  # fmt: skip
    model = build_trajectory_model(params)
    sample = scene_sample(SCENE, params, "scene")
    with torch.no_grad():
        fmap = model.depth.feature_map(torch.as_tensor(sample["depth"], dtype=torch.float32)[None, None])
    batch, objective = _turn_left_batch(sample, fmap, 8), build_trajectory_objective(params)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    # the rate decays to 0, so the last steps settle the plan (at a constant rate, its standing-still
    # commands wander around the 0.05 threshold from step to step, by how the CPU rounds)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0 - step / 150)
    for _ in range(150):
        loss, _ = objective(model.train()(batch), batch, model.logit_scale())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
    state = {"kind": "trajectory", "params": checkpoint.params_json(params), "model": model.state_dict()}
    checkpoint.save(tmp_path / "model" / checkpoint.BEST, state)
    rc, out, err = _predict(
        capsys, tmp_path / "model", "--scene", str(_scene_file(tmp_path, SCENE)), "--safety", "off",
        instruction="turn left 90 degrees",
    )  # fmt: skip
    assert rc == 0, err
    result = json.loads(out)
    assert abs(result["stop_step"] - 10) <= 2 and result["stopped"], result["stop_step"]
    assert abs(math.degrees(result["final_pose"][2]) - 90.0) < 10.0, result["final_pose"]
    assert np.abs(np.asarray(result["commands"])[result["stop_step"] :]).max() < params.evaluate.stop_speed


def test_predict_never_reads_the_mask_of_the_sample(
    capsys: pytest.CaptureFixture, tiny_models: dict, tiny_dataset: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same plan and execution whatever the stored sample's mask says."""
    data = tiny_dataset["generated"] / keys.ZS_LAYOUTS
    sample = str(load(data, columns=[keys.SAMPLE_ID])[keys.SAMPLE_ID][2])
    args = ("--data", str(data), "--sample-id", sample, "--safety", "on")
    rc, honest, err = _predict(capsys, tiny_models["trajectory"], *args)
    assert rc == 0, err
    real_load = predict.load_data
    monkeypatch.setattr(predict, "load_data", lambda path: {**real_load(path), keys.MASK: None})
    rc, corrupted, err = _predict(capsys, tiny_models["trajectory"], *args)
    assert rc == 0, err
    assert json.loads(corrupted) == json.loads(honest)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("[" * 100_000 + "]" * 100_000, r"is nested too deeply \(at most 64 levels\)"),
        ('{"start": [' + "1" * 5000 + ", 0, 0]}", r"holds an integer of 5000 digits \(at most 20\)"),
        ('{"start": [0, 0, NaN]}', r"holds NaN, which is not JSON"),
        ({**SCENE, "circles": [[1.0, 1.0, 0.1, *range(10_000)]]}, r"circles\[0\] must be 3 finite numbers .{,200}$"),
    ],
)
def test_unbounded_scene_json_gets_one_clear_error(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, content: object, message: str
) -> None:
    args = ["predict", "--checkpoint", tiny_models["trajectory"], "--scene", _scene_file(tmp_path, content), "--instruction", "go"]
    refused(capsys, args, message)


def test_a_scene_file_is_read_up_to_its_cap(capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path) -> None:
    """``/dev/zero`` is refused after ``MAX_SCENE_BYTES + 1`` bytes, never read to its end."""
    args = ["predict", "--checkpoint", tiny_models["trajectory"], "--instruction", "go", "--scene"]
    refused(capsys, [*args, "/dev/zero"], r"scene file /dev/zero is larger than 1 MiB")
    big = _scene_file(tmp_path, json.dumps(SCENE) + " " * scene_input.MAX_SCENE_BYTES)
    refused(capsys, [*args, big], r"scene file .*scene\.json is larger than 1 MiB")
    refused(capsys, [*args, tmp_path], r"is a directory")


def _nan_policy(model: torch.nn.Module) -> Callable[[Observation], Plan]:
    """A policy whose plan is NaN, as a checkpoint of NaN weights plans (which the loader refuses)."""

    def plan(obs: Observation) -> Plan:
        nan = torch.full((len(obs.instruction), keys.HORIZON, 3), math.nan, dtype=torch.float64)
        return Plan(nan, nan.clone(), torch.full((len(obs.instruction),), keys.HORIZON))

    return plan


def test_a_non_finite_plan_is_refused_and_never_printed(
    capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(predict, "inference_policy", _nan_policy)
    monkeypatch.setattr(predict, "filter_plan", lambda *a, **k: pytest.fail("a NaN plan was screened"))
    args = ["predict", "--checkpoint", tiny_models["trajectory"], "--scene", _scene_file(tmp_path, SCENE), "--instruction", "go"]
    refused(capsys, args, r"the model produced non-finite values \(NaN or inf\) in its plan's mu and log_var", str(tiny_models["trajectory"]))
    assert capsys.readouterr().out == ""


def test_the_printed_plan_is_strict_json(capsys: pytest.CaptureFixture, tiny_models: dict, tmp_path: Path) -> None:
    rc, out, err = _predict(capsys, tiny_models["trajectory"], "--scene", str(_scene_file(tmp_path, SCENE)))
    assert rc == 0, err
    json.loads(out, parse_constant=lambda name: pytest.fail(f"{name} printed"))
    with pytest.raises(predict.NonFinitePlan, match="in its plan's log_var: the checkpoint m is broken"):
        predict.check_finite(Plan(torch.zeros(1, 2, 3), torch.tensor([[[0.0, math.inf, 0.0]] * 2]), torch.ones(1)), "m")
