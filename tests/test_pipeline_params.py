"""dvc.yaml wiring of the training stages: a change of w_coll reruns train-trajectory only.

The repo's dvc.yaml, params.yaml (made tiny) and src/ are copied into a temporary
git + DVC repository, ``dvc repro train-trajectory`` runs for real, and ``dvc status``
after editing params.yaml names the stages whose params changed.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from train_fixtures import tiny_train_params

REPO = Path(__file__).resolve().parents[1]
UPSTREAM = ("generate", "split", "train-embedding")


def _dvc_stages() -> dict:
    return yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]


def test_every_dvc_param_names_a_key_of_params_yaml():
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    for name, stage in _dvc_stages().items():
        for key in stage.get("params", []):
            section = params
            for part in key.split("."):
                assert isinstance(section, dict) and part in section, f"{name}: {key}"
                section = section[part]


def _run(args: list[str], cwd: Path, env: dict) -> str:
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{args}: {result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    return result.stdout


@pytest.fixture(scope="module")
def pipeline_repo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A temporary git + DVC copy of the project, reproduced up to train-trajectory."""
    root = tmp_path_factory.mktemp("pipeline")
    shutil.copy(REPO / "dvc.yaml", root / "dvc.yaml")
    shutil.copytree(REPO / "src", root / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    raw = tiny_train_params(embedding={"epochs": 1}, trajectory={"epochs": 1})
    raw["world"].update(num_samples=20, zs_instructions_samples=2, zs_layouts_samples=2, zs_values_samples=2, zs_val_samples=2)
    (root / "params.yaml").write_text(yaml.safe_dump(raw))
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "DVC_NO_ANALYTICS": "1",
        "MLFLOW_TRACKING_URI": f"sqlite:///{root / 'mlflow.db'}",
        **{f"GIT_{who}_{what}": value for who in ("AUTHOR", "COMMITTER") for what, value in (("NAME", "t"), ("EMAIL", "t@t"))},
    }
    (root / ".gitignore").write_text("mlflow.db\nmlartifacts/\n")
    for args in (["git", "init", "-q"], ["dvc", "init", "-q"], ["git", "add", "-A"], ["git", "commit", "-qm", "init"]):
        _run(args, root, env)
    _run(["dvc", "repro", "train-trajectory"], root, env)
    return root, env


def _changed_stages(root: Path, env: dict) -> set[str]:
    status = json.loads(_run(["dvc", "status", "--json"], root, env) or "{}")
    return {name.split(":")[-1] for name in status}


def _edit_params(root: Path, **top_level: float) -> None:
    raw = yaml.safe_load((root / "params.yaml").read_text())
    raw.update(top_level)
    (root / "params.yaml").write_text(yaml.safe_dump(raw))


def test_changing_w_coll_reruns_train_trajectory_only(pipeline_repo):
    root, env = pipeline_repo
    changed = _changed_stages(root, env)
    assert not changed & {*UPSTREAM, "train-trajectory"}
    _edit_params(root, w_coll=3.0)
    changed = _changed_stages(root, env)
    assert "train-trajectory" in changed and not changed & set(UPSTREAM)
    _edit_params(root, w_coll=2.1, tau=0.1)  # tau is read by both training stages
    assert {"train-embedding", "train-trajectory"} <= _changed_stages(root, env)
