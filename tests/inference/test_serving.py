"""``zstl.inference.serving`` and ``zstl.inference.registry``: the planner logged and registered in MLflow plans as
``zstl predict`` does, in process and through ``mlflow models serve``; its checkpoint is stored
once; bad input gets a clear error."""

from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Iterator

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from mlflow.exceptions import MlflowException
from mlflow.pyfunc import scoring_server
from mlflow.tracking import MlflowClient
from packaging.utils import canonicalize_name

from card_fixtures import example_headline, example_summary
from eval_fixtures import tiny_models  # noqa: F401  (fixture)
from zstl import tracking
from zstl.schema import keys
from zstl.inference import model_card
from zstl.inference import predict
from zstl.inference import registry, serving
from zstl.models.checkpoint import BEST, params_json, read_checkpoint
from zstl.cli import main
from zstl.core.errors import UserError
from zstl.sim.execution import Plan

REPO = Path(__file__).resolve().parents[2]


def _readme_scene() -> dict:
    """The scene file of the README's section "Planning for your own scene": its first JSON block."""
    text = (REPO / "README.md").read_text()
    start = text.index("```json\n", text.index("## Planning for your own scene")) + len("```json\n")
    return json.loads(text[start : text.index("```", start)])


README_SCENE = _readme_scene()
INSTRUCTION = "take the next left"
WALL_AHEAD = {"walls": [[0.75, 0.0, 0.05, 2.0, 0.0]], "start": [0.0, 0.0, 0.0]}
# a pen whose walls stand 0.1 m beyond the robot disc: a plan that moves at all runs into one
PEN = {
    "walls": [[0.35, 0.0, 0.05, 0.4, 0.0], [-0.35, 0.0, 0.05, 0.4, 0.0], [0.0, 0.35, 0.4, 0.05, 0.0], [0.0, -0.35, 0.4, 0.05, 0.0]],
    "start": [0.0, 0.0, 0.0],
}
URI = "models:/zstl-planner@candidate"
SERVER_START_S = 120
SIGTERM_S = 10  # the server and its worker are gone this soon after SIGTERM to the mlflow process


@pytest.fixture(scope="module")
def store(tiny_models: dict, tiny_dataset: dict, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """A sqlite tracking store with the tiny trajectory model published in it, documented with the
    example summary and headline, from a run that logged the tiny test split; MLflow's global
    tracking and registry URIs are restored afterwards."""
    root = tmp_path_factory.mktemp("mlflow")
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    experiment = client.create_experiment("zstl", artifact_location=(root / "mlartifacts").as_uri())
    run = client.create_run(experiment, tags={"git_commit": "c0ffee" * 6 + "0000"})
    test_split = tracking.dataset_input("test", tiny_dataset["split"] / "test", "testing", tiny_dataset["root"])
    client.log_inputs(run.info.run_id, datasets=[test_split])
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(mlflow.tracking._tracking_service.utils, "_tracking_uri", None)
        patch.setattr(mlflow.tracking._model_registry.utils, "_registry_uri", None)
        version = registry.publish(
            client, run.info.run_id, tiny_models["trajectory"], uri,
            summary=example_summary(), headline=example_headline(), training_data=tiny_dataset["split"] / "train",
        )  # fmt: skip
        yield {"uri": uri, "client": client, "run": run.info.run_id, "version": version, "root": root, "data": tiny_dataset}


def _frame(*rows: tuple[object, str]) -> pd.DataFrame:
    scenes = [s if isinstance(s, str) else json.dumps(s) for s, _ in rows]
    return pd.DataFrame({serving.SCENE: scenes, serving.INSTRUCTION: [text for _, text in rows]})


def _check_shapes(plan: dict) -> None:
    assert np.asarray(plan["mu"]).shape == np.asarray(plan["sigma"]).shape == (keys.HORIZON, 3)
    assert np.asarray(plan["commands"]).shape == (keys.HORIZON, 3)
    assert np.asarray(plan["poses"]).shape == (keys.HORIZON + 1, 3)
    assert {"plan_steps", "stop_step", "final_pose", "stopped"} <= set(plan)  # where the robot stops


def test_the_registered_planner_plans_as_zstl_predict(
    store: dict, tiny_models: dict, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    version = store["client"].get_model_version_by_alias(registry.MODEL_NAME, registry.ALIAS)
    assert version.version == store["version"].version
    model = mlflow.pyfunc.load_model(URI)
    plans = model.predict(_frame((README_SCENE, INSTRUCTION), (README_SCENE, "turn around")))
    assert len(plans) == 2 and plans[0]["instruction"] == INSTRUCTION and plans[1]["instruction"] == "turn around"
    _check_shapes(plans[0])
    scene_file = tmp_path / "scene.json"
    scene_file.write_text(json.dumps(README_SCENE, indent=2))
    args = ["predict", "--checkpoint", str(tiny_models["trajectory"]), "--scene", str(scene_file), "--instruction", INSTRUCTION]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in plans[0].items() if k != "source"} == {k: v for k, v in printed.items() if k != "source"}
    assert plans[0]["mu"] != plans[1]["mu"]


def test_the_signature_names_the_plan_fields_and_the_safety_param(store: dict) -> None:
    model = mlflow.pyfunc.load_model(URI)
    signature = model.metadata.signature
    assert json.loads(serving.EXAMPLE_SCENE) == README_SCENE
    assert signature.inputs.input_names() == [serving.SCENE, serving.INSTRUCTION]
    plan = model.predict(serving.example_input())[0]
    assert signature.outputs.input_names() == list(plan)
    assert signature.params.to_dict() == [{"name": "safety", "default": True, "shape": None, "type": "boolean"}]
    off = model.predict(serving.example_input(), params={"safety": False})[0]
    assert off["mu"] == plan["mu"] and not off["filtered"] and off["candidates_clear"] == 0
    executed = np.clip(off["mu"], -1, 1)
    executed[off["plan_steps"] :] = 0.0  # what the robot executes: nothing after the plan's end
    assert off["commands"] == executed.tolist()
    walled = _frame((PEN, "go around the obstacle ahead"))
    on, off = model.predict(walled)[0], model.predict(walled, params={"safety": False})[0]
    assert on["collision_free"] and on["filtered"] and not off["collision_free"]


def test_the_logged_checkpoint_is_a_hard_link_to_the_source(store: dict, tiny_models: dict) -> None:
    source = tiny_models["trajectory"] / BEST
    logged = store["client"].get_logged_model(store["version"].source.removeprefix("models:/"))
    copy = registry.local_directory(logged.artifact_location) / "artifacts" / BEST
    assert copy.stat().st_ino == source.stat().st_ino and source.stat().st_nlink >= 2
    plan = mlflow.pyfunc.load_model(URI).predict(serving.example_input())[0]
    _check_shapes(plan)


def test_the_link_goes_to_the_dvc_cache_where_dvc_stores_the_checkpoint(tmp_path: Path) -> None:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    subprocess.run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=tmp_path, check=True, env=env)
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / BEST).write_bytes(b"weights" * 100)
    assert registry.dvc_cache_object(tmp_path / "model" / BEST) == tmp_path / "model" / BEST  # not in the cache yet
    subprocess.run([sys.executable, "-m", "dvc", "add", "-q", "model"], cwd=tmp_path, check=True, env=env)
    stored = registry.dvc_cache_object(tmp_path / "model" / BEST)
    assert stored.is_relative_to(tmp_path / ".dvc" / "cache") and stored.read_bytes() == b"weights" * 100
    assert registry.dvc_cache_object(tmp_path.parent / "elsewhere.pt") == tmp_path.parent / "elsewhere.pt"


def test_link_copy_leaves_the_copy_where_it_cannot_link(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source, copy, other = tmp_path / "source.pt", tmp_path / "copy.pt", tmp_path / "other.pt"
    source.write_bytes(b"weights")
    copy.write_bytes(b"weights")
    other.write_bytes(b"changed")
    assert not registry.link_copy(other, source) and other.read_bytes() == b"changed"

    def no_link(*args: object) -> None:
        raise OSError(18, "Invalid cross-device link")

    monkeypatch.setattr(os, "link", no_link)
    assert not registry.link_copy(copy, source)
    assert copy.stat().st_ino != source.stat().st_ino and copy.read_bytes() == b"weights"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.pt", "other.pt", "source.pt"]
    monkeypatch.undo()
    assert registry.link_copy(copy, source) and copy.stat().st_ino == source.stat().st_ino
    assert registry.local_directory("s3://bucket/models") is None


@pytest.mark.parametrize(
    ("scene", "instruction", "message"),
    [
        ('{"start": [0, 0', INSTRUCTION, "row 1: scene is not valid JSON"),
        ({**README_SCENE, "start": [9.0, 0.0, 0.0]}, INSTRUCTION, "row 1: scene: start (9.000, 0.000) puts the robot outside"),
        ({**README_SCENE, "start": [1.5, 0.2, 0.0]}, INSTRUCTION, "row 1: scene: start (1.500, 0.200) is inside an obstacle"),
        ({**README_SCENE, "doors": []}, INSTRUCTION, "row 1: scene: unknown field(s) doors"),
        (README_SCENE, "   ", "row 1: the instruction is empty"),
    ],
)
def test_bad_input_gets_a_clear_error(store: dict, scene: object, instruction: str, message: str) -> None:
    model = mlflow.pyfunc.load_model(URI)
    with pytest.raises(MlflowException) as raised:
        model.predict(_frame((README_SCENE, INSTRUCTION), (scene, instruction)))
    assert message in raised.value.message and raised.value.error_code == "INVALID_PARAMETER_VALUE"


def test_a_model_that_cannot_plan_for_scenes_is_not_logged(store: dict, tiny_models: dict) -> None:
    client = store["client"]
    before = client.search_logged_models([client.get_run(store["run"]).info.experiment_id])
    with pytest.raises(UserError, match="lidar.context=future"):
        registry.log_planner(client, store["run"], tiny_models["future"])
    assert len(client.search_logged_models([client.get_run(store["run"]).info.experiment_id])) == len(before)


# ----- a self-contained, documented model ------------------------------------------------

NOT_FOR_PLANNING = ("dvc", "matplotlib", "vl-convert-python", "zstl")


def _logged_dir(store: dict) -> Path:
    logged = store["client"].get_logged_model(store["version"].source.removeprefix("models:/"))
    return registry.local_directory(logged.artifact_location)


def test_the_logged_model_carries_its_code_and_pins_its_requirements(store: dict) -> None:
    directory = _logged_dir(store)
    pins = dict(line.split("==") for line in (directory / "requirements.txt").read_text().split())
    assert pins == {name: importlib.metadata.version(name) for name in serving.PLANNING_DISTRIBUTIONS}
    assert not set(pins) & set(NOT_FOR_PLANNING) and "mlflow" not in pins  # mlflow-skinny: no server, no matplotlib
    flavor = yaml.safe_load((directory / "MLmodel").read_text())["flavors"]["python_function"]
    code = directory / flavor["code"] / "zstl"
    assert (code / "inference" / "serving.py").read_text() == Path(serving.__file__).read_text()
    assert (code / "inference" / "model_card.py").is_file() and not list(code.rglob("__pycache__"))


def _module_imports(path: Path) -> set[str]:
    """The top-level names a module imports when it is imported: its imports outside functions and classes."""
    found, pending = set(), list(ast.parse(path.read_text()).body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
        elif not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            pending.extend(ast.iter_child_nodes(node))
    return found


PLAN_IN_A_FRESH_INTERPRETER = """
import json, sys
import mlflow.pyfunc
from mlflow.models import Model
model = mlflow.pyfunc.load_model(sys.argv[1])
model.predict(Model.load(sys.argv[1]).load_input_example(sys.argv[1]))
files = {name: getattr(module, "__file__", None) for name, module in sys.modules.items() if name.startswith("zstl.")}
zstl = {name: file for name, file in files.items() if file}  # not the namespace packages
print(json.dumps({"modules": sorted({name.split(".")[0] for name in sys.modules}), "zstl": zstl}))
"""


def test_planning_imports_its_requirements_and_no_dvc_plotting_or_vega(store: dict, tmp_path: Path) -> None:
    """A fresh interpreter loads the logged model and plans: zstl comes from the model's code, no
    module of dvc, matplotlib or vl-convert is imported, and every distribution that a loaded
    zstl module imports is a requirement."""
    directory = _logged_dir(store)
    done = subprocess.run(
        [sys.executable, "-c", PLAN_IN_A_FRESH_INTERPRETER, str(directory)], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    answer = json.loads(done.stdout.splitlines()[-1])
    assert not {"dvc", "dvc_data", "matplotlib", "vl_convert"} & set(answer["modules"])
    assert all(Path(file).is_relative_to(directory / "code") for file in answer["zstl"].values())
    owners = importlib.metadata.packages_distributions()
    required = {canonicalize_name(name) for name in serving.PLANNING_DISTRIBUTIONS}
    for name, file in answer["zstl"].items():
        for top in _module_imports(Path(file)) - set(sys.stdlib_module_names) - {"zstl", "__future__"}:
            assert {canonicalize_name(d) for d in owners.get(top, [top])} & required, f"{name} imports {top}"


def test_the_version_is_described_by_its_model_card_and_tagged(store: dict, tiny_models: dict) -> None:
    client, version = store["client"], store["version"]
    registered = client.get_registered_model(registry.MODEL_NAME)
    assert registered.description == registry.MODEL_DESCRIPTION
    card = (_logged_dir(store) / model_card.CARD_FILE).read_text()
    assert version.description.startswith(card) and f"{model_card.CARD_FILE}`." in version.description
    assert "| test, open loop | pose success (%) | 65.5 | 57.9–72.3 | 165 |" in card
    tags = client.get_model_version(registry.MODEL_NAME, version.version).tags
    assert tags["eval/test.pose_success"] == "65.45" and tags["eval/embedding.zero_shot_acc"] == "91.52"
    assert tags["eval/safety.collision_free"] == "100"
    data = store["data"]
    assert tags["zstl.data.train"] == tracking.dvc_hash(data["split"] / "train") != tags["zstl.data.test"]
    assert tags["zstl.data.test"] == tracking.dvc_hash(data["split"] / "test")
    assert tags["zstl.git_commit"] == "c0ffee" * 6 + "0000"
    state, params = read_checkpoint(tiny_models["trajectory"], "trajectory")
    assert tags["zstl.params_sha256"] == hashlib.sha256(params_json(params).encode()).hexdigest()
    assert tags["zstl.checkpoint_sha256"] == (tiny_models["trajectory"] / f"{BEST}.sha256").read_text().split()[0]
    for key in ("zstl.git_commit", "zstl.params_sha256", "zstl.checkpoint_sha256"):
        assert f"* {key}: `{tags[key]}`" in card
    assert f"| train | `{tags['zstl.data.train']}` |" in card


def test_the_report_is_linked_from_the_version_its_alias_points_at(store: dict, tmp_path: Path) -> None:
    client = store["client"]
    run = client.create_run(client.get_run(store["run"]).info.experiment_id)
    (tmp_path / "report.md").write_text("# report\n")
    client.log_artifact(run.info.run_id, str(tmp_path / "report.md"))
    linked = registry.link_report(client, run.info.run_id, "report.md", registry.ALIAS)
    assert linked.version == client.get_model_version_by_alias(registry.MODEL_NAME, registry.ALIAS).version
    uri = linked.tags[registry.REPORT_TAG]
    assert uri == f"{run.info.artifact_uri}/report.md"
    assert Path(registry.local_directory(uri)).read_text() == "# report\n"
    assert registry.link_report(client, run.info.run_id, "report.md", "no-such-alias") is None
    empty = f"sqlite:///{tmp_path / 'empty.db'}"
    elsewhere = MlflowClient(tracking_uri=empty, registry_uri=empty)  # no zstl-planner registered there
    experiment = elsewhere.create_experiment("zstl", artifact_location=(tmp_path / "artifacts").as_uri())
    assert registry.link_report(elsewhere, elsewhere.create_run(experiment).info.run_id, "report.md") is None


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.load(response)
    except urllib.error.HTTPError as exc:
        return exc.code, json.load(exc)


def _wait_for_ping(server: subprocess.Popen, url: str, stderr: Path) -> None:
    deadline = time.monotonic() + SERVER_START_S
    while time.monotonic() < deadline:
        if server.poll() is not None:
            pytest.fail(f"mlflow models serve exited with {server.returncode}:\n{stderr.read_text()[-4000:]}")
        try:
            with urllib.request.urlopen(f"{url}/ping", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    pytest.fail(f"mlflow models serve did not answer /ping in {SERVER_START_S} s:\n{stderr.read_text()[-4000:]}")


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _stop(server: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """End the server and its uvicorn worker, which outlives it by a second or two: its whole process group."""
    if _group_alive(server.pid):
        os.killpg(server.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while _group_alive(server.pid) and time.monotonic() < deadline:
        server.poll()  # reaps the server once it exits
        time.sleep(0.1)
    if _group_alive(server.pid):
        os.killpg(server.pid, signal.SIGKILL)
    server.wait()


def test_the_planner_serves_plans_and_clear_errors(store: dict, tmp_path: Path) -> None:
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    mlflow_cli = Path(sys.executable).with_name("mlflow")
    command = [str(mlflow_cli), "models", "serve", "-m", URI, "--env-manager", "local", "-h", "127.0.0.1", "-p", str(port)]
    env = {**os.environ, "MLFLOW_TRACKING_URI": store["uri"], "UVICORN_TIMEOUT_GRACEFUL_SHUTDOWN": "2"}
    stderr = tmp_path / "serve.err"
    with open(stderr, "w") as err:
        server = subprocess.Popen(command, env=env, cwd=tmp_path, stdout=err, stderr=err, start_new_session=True)
    try:
        _wait_for_ping(server, url, stderr)
        rows = _frame((README_SCENE, INSTRUCTION), (WALL_AHEAD, "go around the obstacle ahead")).to_dict("records")
        status, answer = _post(f"{url}/invocations", {"dataframe_records": rows})
        assert status == 200 and list(answer) == ["predictions"] and len(answer["predictions"]) == 2
        for plan, start in zip(answer["predictions"], (README_SCENE["start"], WALL_AHEAD["start"])):
            _check_shapes(plan)
            assert plan["collision_free"] and plan["poses"][0] == start  # the safety filter is on by default
        bad = {**README_SCENE, "start": [9.0, 0.0, 0.0]}
        status, answer = _post(f"{url}/invocations", {"dataframe_records": _frame((bad, INSTRUCTION)).to_dict("records")})
        assert status == 400 and answer["error_code"] == "INVALID_PARAMETER_VALUE"
        assert "row 0: scene: start (9.000, 0.000) puts the robot outside the 8 m arena" in answer["message"]
        null = [*rows, {serving.SCENE: None, serving.INSTRUCTION: INSTRUCTION}]
        _check_refusal(*_post(f"{url}/invocations", {"dataframe_records": null}), "row 2: scene must be a string")
        _check_refusal(*_post(f"{url}/invocations", {"dataframe_records": rows * 33}), "the request has 66 rows; at most 64")
        assert server.poll() is None
        _check_sigterm_stops(server)
    finally:
        _stop(server)
    assert not _group_alive(server.pid)


def _check_sigterm_stops(server: subprocess.Popen) -> None:
    """SIGTERM to the ``mlflow`` process alone: its uvicorn worker, started with PR_SET_PDEATHSIG,
    gets SIGTERM when it dies, and the whole process group is gone within ``SIGTERM_S``
    (``UVICORN_TIMEOUT_GRACEFUL_SHUTDOWN`` cuts requests still running after 2 s)."""
    os.kill(server.pid, signal.SIGTERM)
    deadline = time.monotonic() + SIGTERM_S
    while _group_alive(server.pid) and time.monotonic() < deadline:
        server.poll()
        time.sleep(0.1)
    assert not _group_alive(server.pid), f"the server's processes outlived SIGTERM by {SIGTERM_S} s"


def test_an_experiment_gets_its_own_alias_and_leaves_candidate(store: dict, tiny_models: dict) -> None:
    assert registry.alias_for(None) == registry.ALIAS and registry.alias_for("paler-axon") == "paler-axon"
    client = store["client"]
    before = client.get_model_version_by_alias(registry.MODEL_NAME, registry.ALIAS).version
    version = registry.publish(client, store["run"], tiny_models["trajectory"], store["uri"], alias="paler-axon")
    assert client.get_model_version_by_alias(registry.MODEL_NAME, "paler-axon").version == version.version
    assert client.get_model_version_by_alias(registry.MODEL_NAME, registry.ALIAS).version == before != version.version


# ----- bounds and errors, through the scoring server's own request handling ------------


@pytest.fixture(scope="module")
def served(store: dict) -> mlflow.pyfunc.PyFuncModel:
    return mlflow.pyfunc.load_model(URI)


def _invoke(model: mlflow.pyfunc.PyFuncModel, body: object) -> tuple[int, dict]:
    """What ``mlflow models serve`` answers to a JSON request: ``scoring_server.invocations``, with
    its FastAPI wrapper's mapping of an ``MlflowException`` to a status and a body."""
    data = body if isinstance(body, bytes) else json.dumps(body)
    try:
        result = scoring_server.invocations(data, "application/json", model, model.metadata.get_input_schema())
    except MlflowException as exc:
        return exc.get_http_status_code(), json.loads(exc.serialize_as_json())
    return result.status, json.loads(result.response)


def _records(*rows: dict) -> dict:
    return {"dataframe_records": [{serving.SCENE: serving.EXAMPLE_SCENE, serving.INSTRUCTION: INSTRUCTION}, *rows]}


def _check_refusal(status: int, answer: dict, message: str, code: int = 400) -> None:
    """A short answer naming the problem: no stack trace, no dump of the input."""
    assert status == code and message in answer["message"], answer
    assert "stack_trace" not in answer and "Failed to predict" not in answer["message"]
    assert len(json.dumps(answer)) < 600 and "site-packages" not in json.dumps(answer)


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ({serving.INSTRUCTION: None}, "row 1: instruction must be a string (the instruction), got null"),
        ({serving.INSTRUCTION: 5}, "row 1: instruction must be a string (the instruction), got a number"),
        ({serving.SCENE: README_SCENE}, "row 1: scene must be a string (the scene's JSON text), got an object"),
        ({serving.SCENE: "[" * 100_000 + "]" * 100_000}, "row 1: scene is nested too deeply (at most 64 levels)"),
        ({serving.SCENE: '{"start": [' + "1" * 5000 + ", 0, 0]}"}, "row 1: scene holds an integer of 5000 digits"),
        ({serving.SCENE: '{"start": [0, 0, Infinity]}'}, "row 1: scene holds Infinity, which is not JSON"),
        ({serving.SCENE: json.dumps({**README_SCENE, "circles": [list(range(5000))]})}, "row 1: scene: circles[0] must be"),
    ],
)
def test_a_bad_row_gets_a_short_400_naming_it(
    served: mlflow.pyfunc.PyFuncModel, monkeypatch: pytest.MonkeyPatch, row: dict, message: str
) -> None:
    monkeypatch.setattr(serving, "plan", lambda *a: pytest.fail("a row was planned before every row was checked"))
    bad = {serving.SCENE: serving.EXAMPLE_SCENE, serving.INSTRUCTION: INSTRUCTION, **row}
    _check_refusal(*_invoke(served, _records(bad)), message)


def test_requests_over_the_row_and_byte_caps_are_refused_before_any_row_is_read(
    served: mlflow.pyfunc.PyFuncModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(serving, "parse_scene_json", lambda *a: pytest.fail("a row was read"))
    rows = [{serving.SCENE: "{}", serving.INSTRUCTION: "go"}] * 64
    _check_refusal(*_invoke(served, _records(*rows)), "the request has 65 rows; at most 64 are planned per request (ZSTL_SERVE_MAX_ROWS)")
    big = {serving.SCENE: " " * 600_000, serving.INSTRUCTION: "go"}
    _check_refusal(*_invoke(served, _records(big, big)), "scenes and instructions are 1200")
    assert "at most 1048576 are planned per request (ZSTL_SERVE_MAX_REQUEST_BYTES)" in _invoke(served, _records(big, big))[1]["message"]


def test_the_caps_are_set_by_environment_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    assert serving.Limits.from_environment() == serving.Limits(64, 1 << 20)
    monkeypatch.setenv(serving.MAX_ROWS, "8")
    monkeypatch.setenv(serving.MAX_REQUEST_BYTES, "4096")
    limits = serving.Limits.from_environment()
    assert limits == serving.Limits(8, 4096)
    with pytest.raises(MlflowException, match="the request has 9 rows; at most 8"):
        limits.check(["{}"] * 9, ["go"] * 9)
    with pytest.raises(MlflowException, match="are 4097 bytes; at most 4096"):
        limits.check(["x" * 4095], ["go"])
    for bad in ("0", "-1", "lots", "1" * 40):
        monkeypatch.setenv(serving.MAX_ROWS, bad)
        with pytest.raises(UserError, match="ZSTL_SERVE_MAX_ROWS must be a positive integer"):
            serving.Limits.from_environment()


def test_a_non_finite_plan_is_a_500_naming_the_checkpoint(
    served: mlflow.pyfunc.PyFuncModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A checkpoint whose weights are NaN plans NaN (the loader refuses such weights; the policy is patched)."""

    def nan_policy(obs: object) -> Plan:
        nan = torch.full((1, keys.HORIZON, 3), float("nan"), dtype=torch.float64)
        return Plan(nan, torch.zeros_like(nan), torch.full((1,), keys.HORIZON))

    monkeypatch.setattr(served.unwrap_python_model(), "policy", nan_policy)
    monkeypatch.setattr(predict, "filter_plan", lambda *a, **k: pytest.fail("a NaN plan was screened"))
    status, answer = _invoke(served, _records())
    _check_refusal(status, answer, "row 0: the model produced non-finite values (NaN or inf) in its plan's mu", 500)
    assert "the checkpoint best.pt (SHA-256 " in answer["message"] and "/" not in answer["message"]


def test_a_fault_of_the_planner_is_a_500_without_its_traceback(
    served: mlflow.pyfunc.PyFuncModel, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(*args: object) -> None:
        raise IndexError("an internal bug")

    monkeypatch.setattr(serving, "summary", broken)
    status, answer = _invoke(served, _records())
    _check_refusal(status, answer, "row 0: the planner failed (an internal error, logged by the server)", 500)
    assert "an internal bug" not in answer["message"] and "an internal bug" in caplog.text
