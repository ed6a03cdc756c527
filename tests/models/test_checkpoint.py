import hashlib
import random

import numpy as np
import pytest
import torch

from train_fixtures import tiny_train_params, trained  # noqa: F401
from zstl.models import checkpoint
from zstl.config import params_from_dict
from zstl.core.atomic import write_bytes
from zstl.core.errors import CheckpointError, UserError


def payload(**extra):
    return {"kind": "trajectory", "params": "{}", "model": {"w": torch.arange(3)}, **extra}


def test_save_is_atomic_and_loads_weights_only(tmp_path):
    path = tmp_path / "c.pt"
    checkpoint.save(path, payload(meta={"epoch": 2, "best": 0.5, "names": ["a"]}))
    with pytest.raises(Exception):
        checkpoint.save(path, {"bad": lambda: 0})  # cannot be pickled: the old file stays
    state = torch.load(path, weights_only=True)
    assert torch.equal(state["model"]["w"], torch.arange(3)) and state["meta"]["epoch"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt", "c.pt.sha256"]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert (tmp_path / "c.pt.sha256").read_text() == f"{digest}  c.pt\n"
    assert checkpoint.load(path)["meta"]["epoch"] == 2


def test_a_crash_between_the_renames_leaves_a_loadable_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "c.pt"
    checkpoint.save(path, payload(epoch=1))
    writes = []

    def crash_on_the_third_write(target, data):
        writes.append(target)
        if len(writes) == 3:
            raise KeyboardInterrupt
        write_bytes(target, data)

    monkeypatch.setattr(checkpoint, "write_bytes", crash_on_the_third_write)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save(path, payload(epoch=2))
    assert len((tmp_path / "c.pt.sha256").read_text().splitlines()) == 2
    assert checkpoint.load(path)["epoch"] == 2


def test_missing_or_corrupt_checkpoint_is_a_user_error(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        checkpoint.load(tmp_path / "none.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt has no SHA-256 file bad.pt.sha256"):
        checkpoint.load(tmp_path / "bad.pt")
    (tmp_path / "bad.pt.sha256").write_text(hashlib.sha256(b"not a checkpoint").hexdigest() + "  bad.pt\n")
    with pytest.raises(CheckpointError, match="cannot read checkpoint .*bad.pt"):
        checkpoint.load(tmp_path / "bad.pt")


def test_altered_bytes_are_refused(tmp_path):
    path = tmp_path / "c.pt"
    checkpoint.save(path, payload())
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 256] = bytes(256)
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="c.pt does not match its SHA-256 in c.pt.sha256"):
        checkpoint.load(path)


@pytest.mark.parametrize(
    "state, message",
    [
        (torch.zeros(3), "it holds a Tensor, not a dict"),
        ({"kind": "trajectory", "model": {}}, "it has no 'params'"),
        ({"params": "{}"}, "it has no 'kind', 'model'"),
        (payload(kind="other"), "'kind', 'params' or 'model' has the wrong type"),
    ],
    ids=["tensor", "no-params", "no-kind-model", "bad-kind"],
)
def test_a_malformed_payload_is_a_checkpoint_error_naming_the_file(tmp_path, state, message):
    checkpoint.save(tmp_path / "m.pt", state)
    with pytest.raises(CheckpointError, match=f"{tmp_path / 'm.pt'} is not a zstl checkpoint: {message}"):
        checkpoint.load(tmp_path / "m.pt")


class Exploit:
    def __reduce__(self):
        return (print, ("pwned",))


def test_a_pickled_object_is_refused_without_the_unsafe_advice(tmp_path):
    checkpoint.save(tmp_path / "p.pt", payload(extra=Exploit()))
    with pytest.raises(CheckpointError) as info:
        checkpoint.load(tmp_path / "p.pt")
    message = str(info.value)
    assert "p.pt is not a zstl checkpoint" in message and "must not be loaded with weights_only turned off" in message
    assert "Weights only load failed" not in message and "re-running" not in message.lower()


def test_rng_state_round_trips_through_a_weights_only_file(tmp_path):
    state = checkpoint.rng_state()
    checkpoint.save(tmp_path / "rng.pt", payload(rng=state))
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
