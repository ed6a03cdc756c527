"""The trajectory model's text pathway: numeral and sentence tokens beside the adapter's or the
[CLS] token, their gradients, numeral tokens that read the value, text noise in training only,
and a tiny model that plans an unseen angle between two trained ones."""

from __future__ import annotations

import pytest
import torch

from models.test_trajectory import _turn_batch  # tests/ is on the path: pyproject.toml's pythonpath
from zstl.config import LidarConfig, Params, TextConfig, TrajectoryConfig
from zstl.models.trajectory import build_trajectory_model
from zstl.sim.execution import execute_plan
from zstl.training.losses import gaussian_nll, pose_loss, stop_loss

B = 2
DIM = 16
INSTRUCTIONS = ["turn left 30 degrees", "go forward 1.5 m, then turn right forty-five degrees"]
SMALL = {
    "dim": DIM, "heads": 2, "layers": 2, "contrastive_pairs": {}, "freeze_vision": False, "stop_head": False, "numeral_tokens": 0,
    "modes": 1,
}  # fmt: skip


def _params(**trajectory) -> Params:
    return Params(
        text=TextConfig(model="tiny-random-bert"),
        lidar=LidarConfig(channels=4),
        trajectory=TrajectoryConfig(**(SMALL | trajectory)),
    )


def _batch(instructions: list[str]) -> dict:
    """Random perception as precomputed feature maps and LiDAR scans, one scene per instruction."""
    g = torch.Generator().manual_seed(0)
    b = len(instructions)
    return {
        "depth_features": torch.rand(b, 512, 7, 7, generator=g),
        "lidar": torch.rand(b, 51, 360, generator=g) * 2 - 1,
        "instruction": instructions,
    }


@pytest.mark.parametrize(
    ("pathway", "tokens"),
    [
        ({"text_pathway": "adapter", "text_tokens": 4}, 4),
        ({"text_pathway": "adapter", "text_tokens": 4, "numeral_tokens": 2}, 6),
        ({"text_pathway": "adapter", "text_tokens": 4, "numeral_tokens": 2, "sentence_token": True}, 7),
        ({"text_pathway": "sentence", "text_tokens": 4, "numeral_tokens": 2}, 6),
        ({"text_pathway": "cls", "text_tokens": 1}, 1),
        ({"text_pathway": "cls", "text_tokens": 1, "numeral_tokens": 1, "sentence_token": True}, 3),
    ],
)
def test_numeral_and_sentence_tokens_join_the_text_tokens(pathway, tokens):
    """Each numeral slot and the sentence token add one context token to the adapter's (or the
    [CLS] token); the decoder reads 100 perception tokens and these, and plans all 50 steps."""
    torch.manual_seed(0)
    model = build_trajectory_model(_params(**pathway))
    contexts = []
    model.decoder.register_forward_pre_hook(lambda module, args: contexts.append(args[0].shape))
    assert model.text_tokens(INSTRUCTIONS).shape == (B, tokens, DIM)
    assert model(_batch(INSTRUCTIONS))["mu"].shape == (B, 50, 3)
    assert contexts == [(B, 100 + tokens, DIM)]


def test_the_plan_backpropagates_into_the_numeral_and_sentence_tokens():
    torch.manual_seed(0)
    model = build_trajectory_model(_params(numeral_tokens=2, sentence_token=True)).train()
    model(_batch(INSTRUCTIONS))["mu"].square().mean().backward()
    reached = {
        "numerals.value_direction.weight": model.numerals.value_direction.weight,
        "numerals.unit_embedding.weight": model.numerals.unit_embedding.weight,
        **{f"sentence.{name}": p for name, p in model.sentence.named_parameters()},
    }
    for name, p in reached.items():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_the_sentence_pathway_reads_the_mean_token_state_alone():
    """Its tokens are a function of the mean of the valid token states: the same mean gives the
    same tokens whatever the tokens' order or padding, and every parameter gets a gradient."""
    torch.manual_seed(0)
    model = build_trajectory_model(_params(text_pathway="sentence", text_tokens=3, text_noise=0.0)).eval()
    adapter = model.text_adapter
    states, mask = model.text.token_states(INSTRUCTIONS)
    reordered = states.flip(1).clone()
    padded = torch.cat([states, torch.zeros_like(states[:, :2])], dim=1)
    padded_mask = torch.cat([mask, torch.zeros_like(mask[:, :2])], dim=1)
    with torch.no_grad():
        tokens = adapter(states, mask)
        torch.testing.assert_close(adapter(padded, padded_mask), tokens)
        torch.testing.assert_close(adapter(reordered, mask.flip(1)), tokens)
        assert (tokens[0] - tokens[1]).abs().max() > 1e-3  # another instruction, other tokens
    assert tokens.shape == (B, 3, DIM)
    model.train()
    model(_batch(INSTRUCTIONS))["mu"].square().mean().backward()
    for name, p in adapter.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_numeral_tokens_read_the_value_not_its_spelling():
    """Another number gives another token; the same number in words gives the same token."""
    torch.manual_seed(0)
    numerals = build_trajectory_model(_params(numeral_tokens=1)).eval().numerals
    with torch.no_grad():
        thirty, sixty, in_words = numerals.encode(
            ["turn left 30 degrees", "turn left 60 degrees", "turn left thirty degrees"]
        )
    assert (thirty - sixty).abs().max() > 1e-3
    assert torch.equal(thirty, in_words)


def test_text_noise_perturbs_the_valid_token_states_in_training_only():
    """In training, each call draws fresh noise of std ``text_noise`` on the valid tokens and
    leaves padding at zero; in evaluation, and with no noise, the states are the backbone's."""
    torch.manual_seed(0)
    instructions = ["stop", "go forward 1.5 m, then turn right forty-five degrees"]
    model = build_trajectory_model(_params(text_noise=0.5))
    clean, mask = model.text.token_states(instructions)
    assert not mask.all()  # "stop" is padded
    model.train()
    (first, first_mask), (second, _) = model.noisy_token_states(instructions), model.noisy_token_states(instructions)
    assert torch.equal(first_mask, mask) and not torch.equal(first, second)
    assert (first[~mask] == 0).all() and (second[~mask] == 0).all()
    assert (first - clean)[mask].std().item() == pytest.approx(0.5, rel=0.2)
    model.eval()
    first, second = model.noisy_token_states(instructions)[0], model.noisy_token_states(instructions)[0]
    assert torch.equal(first, clean) and torch.equal(second, clean)
    quiet = build_trajectory_model(_params(text_noise=0.0)).train()
    torch.testing.assert_close(quiet.noisy_token_states(instructions)[0], quiet.text.token_states(instructions)[0])


def test_token_dropout_drops_tokens_but_cls_in_training_only():
    """In training, each valid token but the first leaves the mask with probability
    ``token_dropout`` and its state becomes zero; in evaluation nothing is dropped, and the
    adapter's gradient still flows through the kept tokens."""
    torch.manual_seed(0)
    instructions = ["go forward 1.5 m, then turn right forty-five degrees"] * 64
    model = build_trajectory_model(_params(text_noise=0.0, token_dropout=0.4))
    clean, mask = model.text.token_states(instructions)
    model.train()
    states, kept = model.noisy_token_states(instructions)
    assert kept[:, 0].all() and (kept <= mask).all()
    assert (states[~kept] == 0).all() and torch.equal(states[kept], clean[kept])
    dropped = (mask & ~kept)[:, 1:].sum().item() / mask[:, 1:].sum().item()
    assert dropped == pytest.approx(0.4, abs=0.05)
    tokens = model.text_adapter(states, kept)  # (B, K, d)
    tokens.sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.text_adapter.parameters() if p.requires_grad)
    model.eval()
    states, kept = model.noisy_token_states(instructions)
    assert torch.equal(kept, mask) and torch.equal(states, clean)






def _left_turns(angles: list[int], scene: dict, g: torch.Generator) -> dict:
    """Left turns on the one ``scene``, each instruction in digits ("turn left 30 degrees"), with
    the expert's commands, mask and poses."""
    b = len(angles)
    return {
        **_turn_batch(angles, g),
        "depth_features": scene["depth_features"].expand(b, -1, -1, -1),
        "lidar": scene["lidar"].expand(b, -1, -1),
        "instruction": [f"turn left {a} degrees" for a in angles],
    }


def test_a_tiny_model_trained_on_two_angles_plans_an_unseen_angle_between_them(one_thread):
    """Trained for seconds on left turns of 30 and 90 degrees on one scene, a model with a numeral
    token and a stop head plans both within a few degrees, and the unseen "turn left 60 degrees"
    as a heading change strictly between theirs; each plan executed as the robot does, clamped and
    ended at its stop step."""
    steps, seed = 200, 0
    torch.manual_seed(seed)
    # A stop head ends each plan: without one, the idle steps after the turn, some 40 of the 50,
    # drift by tens of degrees after seconds of training.
    params = _params(dim=32, ffn_dim=64, dropout=0.0, text_tokens=2, film=True, numeral_tokens=1, stop_head=True)
    world = params.world
    kinematics = {"dt": world.dt, "v_max": world.v_max, "w_max": world.w_max}
    model = build_trajectory_model(params)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1 - step / steps)  # settles the plans
    g = torch.Generator().manual_seed(seed)
    scene = _batch(["stop"])
    for _ in range(steps):
        batch = _left_turns((torch.randint(0, 2, (12,), generator=g) * 60 + 30).tolist(), scene, g)
        out = model(batch)
        nll = gaussian_nll(out["mu"], out["log_var"], batch["actions"], batch["mask"], beta=0.5)
        pose = pose_loss(out["mu"], batch["start"], batch["expert_poses"], batch["mask"], **kinematics)
        loss = nll + pose + stop_loss(out["running_logit"], batch["mask"])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
    batch = _left_turns([30, 60, 90], scene, g)
    with torch.no_grad():
        plan = model.eval().plan(batch)
    heading = execute_plan(plan, batch["start"], world)[1][:, -1, 2]
    thirty, sixty, ninety = torch.rad2deg(heading).tolist()
    assert abs(thirty - 30) < 5 and abs(ninety - 90) < 5, (thirty, ninety)
    assert thirty < sixty < ninety, (thirty, sixty, ninety)
