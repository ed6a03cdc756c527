import pytest
import torch

from train_fixtures import tiny_train_params, write_params
from zstl.config import params_from_dict
from zstl.models import build_trajectory_model
from zstl.models.checkpoint import BEST, load, load_model
from zstl.stages import train_embedding, train_trajectory
from zstl.training.batches import load_split
from zstl.training.mid_task import with_mid_task_views
from zstl.training.objectives import build_trajectory_objective
from zstl.training.score_fit import fit_linear, mixture_head, refit_scores, score_inputs


def _clusters(n: int = 40) -> tuple[torch.Tensor, torch.Tensor]:
    """Two separable clusters in 3-D: x (2n, 3) and their labels (2n,)."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2 * n, 3, generator=g) * 0.3
    x[n:, 0] += 2.0
    return x, torch.cat([torch.zeros(n, dtype=torch.long), torch.ones(n, dtype=torch.long)])


def test_the_linear_fit_starts_from_zero_and_separates_its_target():
    x, y = _clusters()
    linear, loss = fit_linear(x, y, torch.ones(len(y)), classes=2, steps=200, lr=0.05)
    assert (linear(x).argmax(dim=1) == y).all()
    assert loss < 0.1
    again, _ = fit_linear(x, y, torch.ones(len(y)), classes=2, steps=200, lr=0.05)
    assert torch.equal(linear.weight, again.weight) and torch.equal(linear.bias, again.bias)
    zero, _ = fit_linear(x, y, torch.ones(len(y)), classes=2, steps=0, lr=0.05)
    assert not zero.weight.any() and not zero.bias.any()  # from zero: no step, chance


def test_a_sample_of_weight_zero_does_not_train_the_fit():
    x, y = _clusters()
    flipped, weights = y.clone(), torch.ones(len(y))
    flipped[:10], weights[:10] = 1, 0.0  # mislabelled, and weighing nothing
    linear, _ = fit_linear(x, flipped, weights, classes=2, steps=200, lr=0.05)
    assert (linear(x).argmax(dim=1) == y).all()


@pytest.fixture(scope="module")
def mixture_planner(tiny_dataset):
    params = params_from_dict(tiny_train_params(trajectory={"modes": 2}))
    torch.manual_seed(0)
    model = build_trajectory_model(params).eval()
    return model, params, load_split(tiny_dataset["split"] / "train", params.lidar.context)


def test_the_refit_changes_the_scores_alone_and_repeats_exactly(mixture_planner, one_thread):
    model, params, train = mixture_planner
    objective = build_trajectory_objective(params)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    fit = refit_scores(model, objective, train, steps=100, lr=0.05, margin=0.0, batch_size=8)
    after = model.state_dict()
    changed = sorted(k for k in before if not torch.equal(before[k], after[k]))
    assert changed == ["decoder.head.score.bias", "decoder.head.score.weight"]
    assert fit.samples == len(train)
    x, logits, errors = score_inputs(model, objective, train, len(train), batch_size=5)
    assert x.shape == (len(train), params.trajectory.dim) and errors.shape == logits.shape == (len(train), 2)
    hit = (logits.argmax(dim=1) == errors.argmin(dim=1)).float().mean()
    assert fit.after == pytest.approx(float(hit))  # the figure is the model's own choices
    assert fit.after >= fit.before
    score = {k: v.clone() for k, v in mixture_head(model).score.state_dict().items()}
    refit_scores(model, objective, train, steps=100, lr=0.05, margin=0.0, batch_size=8)
    assert all(torch.equal(score[k], v) for k, v in mixture_head(model).score.state_dict().items())


def test_the_refit_reads_only_the_first_rows(mixture_planner, one_thread):
    model, params, train = mixture_planner
    objective = build_trajectory_objective(params)
    fit = refit_scores(model, objective, train, rows=7, steps=10, lr=0.05, margin=0.5, batch_size=4)
    assert fit.samples == 7


def test_a_planner_without_a_mixture_head_has_no_scores_to_refit():
    params = params_from_dict(tiny_train_params(trajectory={"modes": 1}))
    with pytest.raises(ValueError, match="no mixture head"):
        mixture_head(build_trajectory_model(params))
    assert train_trajectory.score_fit(params, build_trajectory_objective(params), None, 0) is None  # the stage skips it


def test_training_with_score_fit_steps_saves_the_refit_scores_in_best(tiny_dataset, tmp_path, one_thread):
    trajectory = {"modes": 2, "score_fit_steps": 50, "score_fit_margin": 0.0, "score_fit_views": "start", "epochs": 1}
    raw = tiny_train_params(trajectory=trajectory)  # the start views: the rows the refit below reads
    raw["embedding"].update(epochs=1, warmup_epochs=0)
    params_path, split = write_params(tmp_path / "params.yaml", raw), tiny_dataset["split"]
    train_embedding.run(params_path, split / "train", split / "val", tmp_path / "embedding", tmp_path / "embedding.csv")
    train_trajectory.run(params_path, split / "train", split / "val", tmp_path / "trajectory", tmp_path / "trajectory.csv", tmp_path / "embedding")
    saved = load(tmp_path / "trajectory" / BEST)
    assert set(saved["finished"]) == {f"score_fit/{k}" for k in ("samples", "loss", "before", "after", "weighted_after")}
    model, params = load_model(tmp_path / "trajectory")
    score = {k: v.clone() for k, v in mixture_head(model).score.state_dict().items()}
    train = load_split(split / "train", params.lidar.context)
    fit = refit_scores(model, build_trajectory_objective(params), train, steps=50, lr=params.trajectory.score_fit_lr, margin=0.0)
    assert fit.after == pytest.approx(saved["finished"]["score_fit/after"])
    assert all(torch.allclose(score[k], v, atol=1e-5) for k, v in mixture_head(model).score.state_dict().items())


def test_score_fit_views_all_refits_on_the_mid_task_views_too(tiny_dataset, tmp_path, one_thread):
    trajectory = {"modes": 2, "score_fit_steps": 20, "epochs": 1, "mid_task": 0.5, "mid_task_categories": "all"}
    raw = tiny_train_params(trajectory={**trajectory, "score_fit_views": "all"})
    raw["embedding"].update(epochs=1, warmup_epochs=0)
    params_path, split = write_params(tmp_path / "params.yaml", raw), tiny_dataset["split"]
    train_embedding.run(params_path, split / "train", split / "val", tmp_path / "embedding", tmp_path / "embedding.csv")
    train_trajectory.run(params_path, split / "train", split / "val", tmp_path / "trajectory", tmp_path / "trajectory.csv", tmp_path / "embedding")
    params = params_from_dict(raw)
    train = load_split(split / "train", params.lidar.context)
    views = with_mid_task_views(train, split / "train", params.world, params.lidar.context, params.seed, "all")
    assert len(views.data) > len(train)  # the tiny split has views to read
    assert load(tmp_path / "trajectory" / BEST)["finished"]["score_fit/samples"] == len(views.data)
