import random

import numpy as np
import pytest
import torch

from train_fixtures import tiny_train_params, trained  # noqa: F401
from zstl import checkpoint
from zstl.config import params_from_dict
from zstl.errors import UserError


def test_save_is_atomic_and_loads_weights_only(tmp_path):
    path = tmp_path / "c.pt"
    checkpoint.save(path, {"w": torch.arange(3), "meta": {"epoch": 2, "best": 0.5, "names": ["a"]}})
    with pytest.raises(Exception):
        checkpoint.save(path, {"bad": lambda: 0})  # cannot be pickled: the old file stays
    state = torch.load(path, weights_only=True)
    assert torch.equal(state["w"], torch.arange(3)) and state["meta"]["epoch"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


def test_missing_or_corrupt_checkpoint_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="not found"):
        checkpoint.load(tmp_path / "none.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="cannot read"):
        checkpoint.load(tmp_path / "bad.pt")


def test_rng_state_round_trips_through_a_weights_only_file(tmp_path):
    state = checkpoint.rng_state()
    checkpoint.save(tmp_path / "rng.pt", {"rng": state})
    draws = (random.random(), np.random.rand(), torch.rand(1).item())
    checkpoint.set_rng_state(checkpoint.load(tmp_path / "rng.pt")["rng"])
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == draws


def test_load_model_rebuilds_from_the_saved_params(trained):
    model, params = checkpoint.load_model(trained["trajectory"])
    assert params == params_from_dict(tiny_train_params())
    assert type(model).__name__ == "TrajectoryModel" and not model.training
    last, _ = checkpoint.load_model(trained["trajectory"] / checkpoint.LAST)
    assert last.state_dict().keys() == model.state_dict().keys()
    embedding, _ = checkpoint.load_model(trained["embedding"], kind="embedding", which="last")
    assert type(embedding).__name__ == "EmbeddingModel"
    with pytest.raises(UserError, match="expected 'trajectory'"):
        checkpoint.load_model(trained["embedding"])
