"""The stop heads: shapes, the progress features, gradients, and progress and length heads that learn
to stop on the exact step of distances they never saw, where a read-out of the state alone cannot."""

from __future__ import annotations

import math

import pytest
import torch

from zstl.config import LidarConfig, Params, TextConfig, TrajectoryConfig
from zstl.config import ConfigError
from zstl.models.numerals import numeral_features
from zstl.models.stop import CountingStopHead, LengthStopHead, LinearStopHead, ProgressStopHead, build_stop_head
from zstl.models.trajectory import build_trajectory_model

B, T, D = 3, 50, 16


def _head(**kw) -> ProgressStopHead:
    return ProgressStopHead(D, metres_per_step=0.1, right_angles_per_step=0.1, max_numerals=2, **kw)


def test_the_linear_head_reads_each_step_state():
    head = LinearStopHead(D)
    h = torch.randn(B, T, D)
    torch.testing.assert_close(head(h), h @ head.weight[0] + head.bias)
    assert head(h).shape == (B, T)


def test_build_stop_head_follows_the_switches():
    kw = {"dt": 0.1, "v_max": 1.0, "w_max": math.pi / 2, "max_numerals": 2}
    assert build_stop_head(D, enabled=False, progress=False, **kw) is None
    assert type(build_stop_head(D, enabled=True, progress=False, **kw)) is LinearStopHead
    head = build_stop_head(D, enabled=True, progress=True, **kw)
    assert isinstance(head, ProgressStopHead)
    torch.testing.assert_close(head.step_scale, torch.tensor([0.1, 0.0, 0.1]))  # metres, -, right angles
    assert type(build_stop_head(D, enabled=True, progress=False, length=True, **kw)) is LengthStopHead
    assert type(build_stop_head(D, enabled=True, progress=False, count=True, **kw)) is CountingStopHead


def test_progress_is_what_the_clamped_commands_executed_before_each_step():
    mu = torch.zeros(1, 6, 3)
    mu[0, :, 0] = torch.tensor([1.0, 1.5, -1.0, 0.5, 0.0, 0.0])  # v; 1.5 executes as 1.0
    mu[0, :, 2] = torch.tensor([0.0, 0.0, 1.0, 1.0, -1.0, 0.0])  # omega
    progress = _head().progress(mu)[0]  # (T, 4) in tenths: distance, heading, |distance|, |heading|
    torch.testing.assert_close(progress[:, 0], torch.tensor([0.0, 1.0, 2.0, 1.0, 1.5, 1.5]))
    torch.testing.assert_close(progress[:, 1], torch.tensor([0.0, 0.0, 0.0, 1.0, 2.0, 1.0]))
    torch.testing.assert_close(progress[:, 2:], progress[:, :2].abs())


def test_the_progress_head_gives_a_logit_per_step_and_no_gradient_to_the_commands():
    head = _head()
    h = torch.randn(B, T, D, requires_grad=True)
    mu = torch.randn(B, T, 3, requires_grad=True)
    logits = head(h, mu, numeral_features(["go 1.7 m", "turn 45 degrees", "stop"]))
    assert logits.shape == (B, T)
    logits.sum().backward()
    assert mu.grad is None  # the stop loss does not move the plan
    assert h.grad is not None and h.grad.abs().sum() > 0
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())


def test_the_progress_head_checks_its_quantity_slots():
    with pytest.raises(ValueError, match="quantities of shape"):
        _head()(torch.randn(B, T, D), torch.randn(B, T, 3), numeral_features(["go 1 m"] * B, max_numerals=3))


def _distance_task(distances: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Full-speed forward plans, "drive <d> m" instructions, uninformative states, and the mask."""
    n = len(distances)
    mu = torch.zeros(n, T, 3)
    mu[..., 0] = 1.0
    quantities = numeral_features([f"drive {d:.1f} m" for d in distances.tolist()])
    steps = torch.round(distances / 0.1).long()
    running = (torch.arange(T)[None] < steps[:, None]).float()  # (N, T)
    return torch.zeros(n, T, D), mu, quantities, running, steps


def _fit(head: torch.nn.Module, distances: torch.Tensor, epochs: int = 600) -> None:
    h, mu, quantities, running, _ = _distance_task(distances)
    optimiser = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(epochs):
        optimiser.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(head(h, mu, quantities), running)
        loss.backward()
        optimiser.step()


def _exact_stops(head: torch.nn.Module, distances: torch.Tensor) -> float:
    h, mu, quantities, _, steps = _distance_task(distances)
    with torch.no_grad():
        below = head(h, mu, quantities) < 0
    stop = torch.where(below.any(1), below.int().argmax(1), torch.full_like(steps, T))
    return (stop == steps).float().mean().item()


def test_the_progress_head_stops_on_the_exact_step_of_unseen_distances():
    """Trained on 0.3-3.0 m without 0.7, 1.7 and 2.7 m, it stops on their exact 0.1 m step; a linear
    read-out of states that do not carry the distance cannot."""
    torch.manual_seed(0)
    grid = torch.arange(3, 31).double() / 10
    held_out = torch.tensor([0.7, 1.7, 2.7], dtype=torch.float64)
    seen = grid[~torch.isclose(grid[:, None], held_out[None]).any(1)].float()
    head = _head()
    _fit(head, seen)
    assert _exact_stops(head, held_out.float()) == 1.0
    assert _exact_stops(head, seen) == 1.0
    linear = LinearStopHead(D)
    _fit(linear, seen, epochs=100)
    assert _exact_stops(linear, held_out.float()) < 0.5


def _params(**trajectory) -> Params:
    return Params(
        text=TextConfig(model="tiny-random-bert"),
        lidar=LidarConfig(channels=4),
        trajectory=TrajectoryConfig(dim=D, heads=2, layers=1, freeze_vision=False, **({"modes": 1} | trajectory)),
    )


@pytest.mark.parametrize("decoder", ["transformer", "lstm"])
def test_a_model_with_the_progress_head_reads_the_instructions_quantities(decoder):
    torch.manual_seed(0)
    model = build_trajectory_model(_params(decoder=decoder, stop_progress=True)).eval()
    assert isinstance(model.decoder.running, ProgressStopHead)
    batch = {
        "depth": torch.rand(2, 1, 224, 224),
        "lidar": torch.rand(2, 51, 360),
        "instruction": ["go forward 1.7 m", "turn left 40 degrees"],
    }
    tokens = model.tokens(batch)
    torch.testing.assert_close(tokens["numeral_values"], numeral_features(batch["instruction"])[1])
    with torch.no_grad():
        logits = model.decode(tokens)[2]
        changed = dict(batch, instruction=["go forward 2.3 m", "turn left 40 degrees"])
        other = model.decode(model.tokens(changed))[2]
    assert logits.shape == (2, T)
    assert not torch.equal(logits[0], other[0])


def test_stop_progress_needs_a_stop_head():
    with pytest.raises(ConfigError, match="stop_progress needs"):
        TrajectoryConfig(stop_head=False, stop_progress=True)


def test_the_length_head_adds_its_length_minus_the_step():
    torch.manual_seed(0)
    head = LengthStopHead(D)
    h = torch.randn(B, T, D)
    length = head.steps(h)  # (B,)
    assert length.shape == (B,)
    expected = h @ head.step.weight[0] + head.step.bias + (length[:, None] - torch.arange(T)[None] - 0.5)
    torch.testing.assert_close(head(h), expected)


def test_without_its_step_term_the_length_head_runs_the_rounded_length():
    head = LengthStopHead(D)
    with torch.no_grad():
        head.step.weight.zero_()
        head.step.bias.zero_()
        head.length.weight.zero_()
        head.length.bias.copy_(torch.tensor([1.74]))  # 17.4 steps
        head.log_slope.fill_(3.0)
        below = head(torch.randn(B, T, D)) < 0
    assert (below.int().argmax(1) == 17).all()  # the first step under 0.5 is round(17.4)


def test_the_length_head_is_float32_under_bfloat16_autocast_and_trains_every_parameter():
    head = LengthStopHead(D)
    h = torch.randn(B, T, D, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits = head(h.to(torch.bfloat16))
    assert logits.dtype == torch.float32 and logits.shape == (B, T)
    logits.sum().backward()
    assert h.grad is not None and h.grad.abs().sum() > 0
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())


def _distance_states(distances: torch.Tensor) -> torch.Tensor:
    """(N, T, D) states that carry the distance, the same at every step, as a decoder's pooled context does."""
    h = torch.zeros(len(distances), T, D)
    h[..., 0] = distances[:, None]
    h[..., 1] = 1.0
    return h


def test_the_length_head_stops_on_the_exact_step_of_unseen_distances():
    """From states that carry the distance, trained on 0.3-3.0 m without 0.7, 1.7 and 2.7 m, it stops on
    their exact step; the linear head over the same states gives every step one logit and cannot."""
    torch.manual_seed(0)
    grid = torch.arange(3, 31).double() / 10
    held_out = torch.tensor([0.7, 1.7, 2.7], dtype=torch.float64)
    seen = grid[~torch.isclose(grid[:, None], held_out[None]).any(1)].float()

    def exact(head: torch.nn.Module, distances: torch.Tensor, fit: bool) -> float:
        h, steps = _distance_states(distances), torch.round(distances / 0.1).long()
        running = (torch.arange(T)[None] < steps[:, None]).float()
        optimiser = torch.optim.Adam(head.parameters(), lr=1e-2)
        for _ in range(300 if fit else 0):
            optimiser.zero_grad()
            torch.nn.functional.binary_cross_entropy_with_logits(head(h), running).backward()
            optimiser.step()
        with torch.no_grad():
            below = head(h) < 0
        stop = torch.where(below.any(1), below.int().argmax(1), torch.full_like(steps, T))
        return (stop == steps).float().mean().item()

    head = LengthStopHead(D)
    assert exact(head, seen, fit=True) == 1.0
    assert exact(head, held_out.float(), fit=False) == 1.0
    linear = LinearStopHead(D)
    exact(linear, seen, fit=True)
    assert exact(linear, held_out.float(), fit=False) < 0.5


@pytest.mark.parametrize("decoder", ["transformer", "lstm"])
def test_a_model_with_the_length_head_plans_its_stop_from_it(decoder):
    torch.manual_seed(0)
    model = build_trajectory_model(_params(decoder=decoder, stop_length=True)).eval()
    assert isinstance(model.decoder.running, LengthStopHead)
    batch = {"depth": torch.rand(2, 1, 224, 224), "lidar": torch.rand(2, 51, 360), "instruction": ["go 1.7 m", "stop"]}
    with torch.no_grad():
        plan = model.plan(batch)
    assert plan.stop.shape == (2,) and plan.stop.dtype == torch.long


def test_stop_length_needs_a_stop_head_and_excludes_progress():
    with pytest.raises(ConfigError, match="stop_length needs"):
        TrajectoryConfig(stop_head=False, stop_length=True)
    with pytest.raises(ConfigError, match="exclusive"):
        TrajectoryConfig(stop_progress=True, stop_length=True)


def test_the_counting_head_is_each_steps_length_minus_the_step():
    torch.manual_seed(0)
    head = CountingStopHead(D)
    with torch.no_grad():
        head.log_slope.fill_(math.log(2.0))
    h = torch.randn(B, T, D, requires_grad=True)
    logits = head(h)
    length = 10.0 * (h @ head.length.weight[0] + head.length.bias)  # (B, T) steps
    torch.testing.assert_close(logits, 2.0 * (length - torch.arange(T) - 0.5))
    logits.sum().backward()
    assert h.grad is not None and all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())
    with torch.no_grad():
        head.length.weight.zero_()
        assert ((head(h) < 0).int().argmax(1) == 15).all()  # the initial length: 15 steps
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert head(h.detach().to(torch.bfloat16)).dtype == torch.float32


def test_the_counting_head_stops_on_the_exact_step_of_unseen_distances():
    """From step states that carry the distance, trained on 0.3-3.0 m without 0.7, 1.7 and 2.7 m, it stops
    on their exact step: the count is given, so the read-out need only grow with the distance."""
    torch.manual_seed(0)
    grid = torch.arange(3, 31).double() / 10
    held_out = torch.tensor([0.7, 1.7, 2.7], dtype=torch.float64)
    seen = grid[~torch.isclose(grid[:, None], held_out[None]).any(1)].float()
    head = CountingStopHead(D)
    h, steps = _distance_states(seen), torch.round(seen / 0.1).long()
    running = (torch.arange(T)[None] < steps[:, None]).float()
    optimiser = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(300):
        optimiser.zero_grad()
        torch.nn.functional.binary_cross_entropy_with_logits(head(h), running).backward()
        optimiser.step()
    for distances in (seen, held_out.float()):
        with torch.no_grad():
            below = head(_distance_states(distances)) < 0
        assert torch.equal(below.int().argmax(1), torch.round(distances / 0.1).long())
