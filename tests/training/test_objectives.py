import dataclasses
import math

import numpy as np
import pytest
import torch

from zstl.config import Params
from zstl.training import objectives
from zstl.training.losses import info_nce


def test_embedding_objective_is_the_weighted_sum_of_pair_losses():
    objective = objectives.EmbeddingObjective({"text-depth": 1.0, "lidar-action": 0.5})
    g = torch.Generator().manual_seed(0)
    outputs = {m: torch.randn(6, 8, generator=g) for m in ("text", "depth", "lidar", "action")}
    groups = torch.tensor([0, 0, 1, 2, 3, 4])
    total, terms = objective(outputs, {"group": groups}, torch.tensor(10.0))
    td = info_nce(outputs["text"], outputs["depth"], 10.0, groups)
    la = info_nce(outputs["lidar"], outputs["action"], 10.0, groups)
    assert objective.terms == ("infonce_text_depth", "infonce_lidar_action", "total")
    assert torch.allclose(total, td + 0.5 * la) and torch.allclose(terms["infonce_lidar_action"], la)


def _stop_batch() -> dict:
    """Two forward experts that end after 10 steps, in an empty arena."""
    from zstl.sim.kinematics import rollout
    from zstl.sim.geometry import SceneBatch

    actions, mask = torch.zeros(2, 50, 3), torch.zeros(2, 50)
    actions[:, :10, 0], mask[:, :10] = 1.0, 1.0
    start = torch.zeros(2, 3)
    empty = [np.zeros((0, 4))] * 2
    return {
        "actions": actions,
        "mask": mask,
        "start": start,
        "expert_poses": rollout(actions, start, dt=0.1, v_max=1.0, w_max=math.pi / 2, mask=mask),
        "scene": SceneBatch.from_arrays(empty, [np.zeros((0, 5))] * 2, [np.zeros((0, 3))] * 2),
        "group": torch.tensor([0, 0]),
    }


@pytest.mark.parametrize("stop_head", [False, True])
def test_supervised_padding_trains_the_steps_after_the_experts_end(stop_head):
    """A plan that matches the expert and then keeps driving costs nothing under the paper's masked
    losses and costs NLL and pose error once the padded steps are supervised as standing still; the
    stop head's term is the BCE against the mask."""
    batch = _stop_batch()
    driving = torch.zeros(2, 50, 3)
    driving[..., 0] = 1.0  # the expert's command, never ending
    outputs = {"mu": driving, "log_var": torch.zeros(2, 50, 3), "embeddings": {}, "running_logit": torch.zeros(2, 50)}
    terms = {}
    for padded in (False, True):
        trajectory = dataclasses.replace(
            Params().trajectory, modes=1, supervise_padding=padded, stop_head=stop_head, contrastive_pairs={}, nll_beta=0.0
        )
        params = dataclasses.replace(Params(), w_pose=1.0, trajectory=trajectory)
        objective = objectives.build_trajectory_objective(params)
        terms[padded] = objective(outputs, batch, torch.tensor(1.0))[1]
        assert ("stop" in objective.terms) == stop_head == ("stop" in terms[padded])
    assert terms[True]["pose"] > terms[False]["pose"] + 0.5 and terms[True]["nll"] > terms[False]["nll"]
    if stop_head:
        assert terms[True]["stop"].item() == pytest.approx(math.log(2.0))


def _mixture_objective(**overrides) -> objectives.TrajectoryObjective:
    """Two candidates, plain winner-takes-all unless ``overrides`` set ``mode_spread``."""
    settings = {"modes": 2, "mode_spread": 0.0, "contrastive_pairs": {}, "nll_beta": 0.0} | overrides
    trajectory = dataclasses.replace(Params().trajectory, **settings)
    return objectives.build_trajectory_objective(dataclasses.replace(Params(), w_mode=1.0, trajectory=trajectory))


def _two_candidates(expert_first: torch.Tensor) -> dict:
    """Outputs whose candidates are the expert's commands and a turn on the spot, the expert's
    first where ``expert_first`` (B,) is True; the scores favour candidate 1."""
    from zstl.models.trajectory import Mixture

    expert, turn = torch.zeros(2, 50, 3), torch.zeros(2, 50, 3)
    expert[:, :10, 0], turn[..., 2] = 1.0, 1.0
    first = expert_first[:, None, None]
    mu = torch.stack([torch.where(first, expert, turn), torch.where(first, turn, expert)], dim=1)  # (B, 2, T, 3)
    mixture = Mixture(mu, torch.zeros_like(mu), torch.tensor([[0.0, 2.0], [0.0, 2.0]]))
    return {"mu": mu[:, 1], "log_var": torch.zeros(2, 50, 3), "embeddings": {}, "running_logit": torch.zeros(2, 50), "mixture": mixture}


def test_a_mixture_is_trained_on_the_candidate_nearest_the_expert():
    """Winner-takes-all: the candidate whose executed poses lie nearest the expert's is each sample's
    winner, whichever the scores favour; the trajectory terms are the winner's, and ``mode`` is the
    scores' cross-entropy against it."""
    objective = _mixture_objective()
    batch = _stop_batch()
    outputs = _two_candidates(torch.tensor([True, False]))
    assert objective.winners(outputs["mixture"], batch, batch["mask"]).tolist() == [0, 1]
    total, terms = objective(outputs, batch, torch.tensor(1.0))
    assert objective.terms == ("nll", "collision", "contrastive", "pose", "stop", "mode", "total")
    assert terms["pose"].item() < 1e-6  # both winners are the expert itself
    logits = outputs["mixture"].logits
    expected = torch.nn.functional.cross_entropy(logits, torch.tensor([0, 1]))
    assert terms["mode"].item() == pytest.approx(expected.item())
    single = objectives.build_trajectory_objective(dataclasses.replace(Params(), trajectory=dataclasses.replace(
        Params().trajectory, modes=1, mode_spread=0.0, contrastive_pairs={}, nll_beta=0.0)))  # fmt: skip
    losing = single({k: v for k, v in outputs.items() if k != "mixture"} | {"mu": outputs["mixture"].mu[:, 0]}, batch, torch.tensor(1.0))[1]
    assert losing["pose"] > terms["pose"] + 0.5  # candidate 0 alone: sample 1 turns on the spot


def test_only_the_winning_candidate_gets_the_trajectory_gradient():
    objective = _mixture_objective(stop_head=False)
    batch = _stop_batch()
    outputs = _two_candidates(torch.tensor([True, True]))
    mu = outputs["mixture"].mu.clone().requires_grad_(True)
    logits = outputs["mixture"].logits.clone().requires_grad_(True)
    outputs["mixture"] = outputs["mixture"]._replace(mu=mu + 0.01, logits=logits)
    total, _ = objective(outputs, batch, torch.tensor(1.0))
    total.backward()
    assert mu.grad[:, 0].abs().sum() > 0 and mu.grad[:, 1].abs().sum() == 0
    assert logits.grad[:, 0].sum() < 0 < logits.grad[:, 1].sum()  # towards the winner


def test_a_spread_mixture_weighs_the_winner_and_every_candidate():
    """``mode_spread`` e: each trajectory term is ``(1 - e)`` times the winners' plus ``e`` times the mean
    of the terms of candidate 0 alone and candidate 1 alone; ``mode`` is unchanged."""
    batch = _stop_batch()
    outputs = _two_candidates(torch.tensor([True, False]))
    wta = _mixture_objective()(outputs, batch, torch.tensor(1.0))[1]
    objective = _mixture_objective(mode_spread=0.2)
    spread = objective(outputs, batch, torch.tensor(1.0))[1]
    mixture = outputs["mixture"]
    alone = [objective.plan_terms(mixture.mu[:, j], mixture.log_var[:, j], batch, batch["mask"]) for j in range(2)]
    for i, name in enumerate(("nll", "collision", "pose")):
        expected = 0.8 * wta[name] + 0.2 * (alone[0][i] + alone[1][i]) / 2
        assert spread[name].item() == pytest.approx(expected.item(), rel=1e-6, abs=1e-7)
    assert spread["pose"] > wta["pose"] + 0.05  # the losers' turns on the spot now count
    assert spread["mode"].item() == pytest.approx(wta["mode"].item())


def test_a_mode_margin_trains_the_score_only_where_the_candidates_differ():
    """``mode_margin``: sample 0's candidates are the expert and a turn on the spot (a gap far over
    the margin: weight 1), sample 1's are the expert twice (gap 0: weight 0), so ``mode`` is sample
    0's cross-entropy alone; the trajectory terms are those without a margin."""
    batch = _stop_batch()
    outputs = _two_candidates(torch.tensor([True, True]))
    mixture = outputs["mixture"]
    same = mixture.mu.clone()
    same[1, 1] = same[1, 0]
    outputs["mixture"] = mixture._replace(mu=same)
    objective = _mixture_objective(mode_margin=0.05)
    weights = objective.score_weights(objective.candidate_errors(outputs["mixture"], batch, batch["mask"]))
    assert weights.tolist() == [1.0, 0.0]
    terms = objective(outputs, batch, torch.tensor(1.0))[1]
    expected = torch.nn.functional.cross_entropy(mixture.logits[:1], torch.tensor([0]))
    assert terms["mode"].item() == pytest.approx(expected.item())
    plain = _mixture_objective()(outputs, batch, torch.tensor(1.0))[1]
    assert plain["mode"].item() == pytest.approx(torch.nn.functional.cross_entropy(mixture.logits, torch.tensor([0, 0])).item())
    for name in ("nll", "collision", "pose", "stop"):
        assert terms[name].item() == plain[name].item()


def test_a_small_gap_weighs_its_share_of_the_margin():
    objective = _mixture_objective(mode_margin=0.1)
    errors = torch.tensor([[0.30, 0.32], [0.50, 0.10], [0.2, 0.2]])  # gaps 0.02, 0.4, 0
    assert objective.score_weights(errors).tolist() == pytest.approx([0.2, 1.0, 0.0])
    assert _mixture_objective().score_weights(errors) is None


def test_with_a_spread_the_losing_candidate_learns_too():
    """Both candidates get the trajectory gradient, the loser through its share of the spread."""
    objective = _mixture_objective(stop_head=False, mode_spread=0.1)
    batch = _stop_batch()
    outputs = _two_candidates(torch.tensor([True, True]))
    mu = outputs["mixture"].mu.clone().requires_grad_(True)
    outputs["mixture"] = outputs["mixture"]._replace(mu=mu + 0.01)
    objective(outputs, batch, torch.tensor(1.0))[0].backward()
    assert 0 < mu.grad[:, 1].abs().sum() and mu.grad[:, 0].abs().sum() > 0
