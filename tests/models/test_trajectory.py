"""Trajectory model: shapes of both decoders and LiDAR encoders, context, heads,
frozen vision, encoder transfer from the embedding model, and a real generated batch."""

from __future__ import annotations

import pytest
import torch

from zstl.training.batches import BatchLoader, load_split
from zstl.config import EmbeddingConfig, LidarConfig, Params, TextConfig, TrajectoryConfig
from zstl.sim.kinematics import execute
from zstl.training.losses import collision_loss, contrastive_loss, gaussian_nll, stop_loss, total_loss
from zstl.sim.geometry import collision_free, path_clearance
from zstl.models.embedding import build_embedding_model
from zstl.models.trajectory import LOG_VAR_MAX, build_trajectory_model, load_encoders_from_embedding

B = 2
# the paper's model: one [CLS] text token, no FiLM, a trainable ResNet-18, no stop head
PAPER_MODEL = {
    "text_pathway": "cls", "text_tokens": 1, "numeral_tokens": 0, "film": False, "freeze_vision": False, "stop_head": False,
    "modes": 1,
}  # fmt: skip


def _params(encoder: str = "conv", **trajectory) -> Params:
    return Params(
        text=TextConfig(model="tiny-random-bert"),
        lidar=LidarConfig(channels=4, encoder=encoder),
        embedding=EmbeddingConfig(dim=16, action_hidden=8),
        trajectory=TrajectoryConfig(dim=16, heads=2, layers=2, **(PAPER_MODEL | trajectory)),
    )


def _batch() -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "depth": torch.rand(B, 1, 224, 224, generator=g),
        "lidar": torch.rand(B, 51, 360, generator=g) * 2 - 1,
        "instruction": ["turn left ninety degrees", "stop"],
        "actions": torch.rand(B, 50, 3, generator=g) * 2 - 1,
        "mask": torch.ones(B, 50),
    }


@pytest.mark.parametrize("encoder", ["conv", "bilstm"])
@pytest.mark.parametrize("decoder", ["transformer", "lstm"])
def test_output_shapes(encoder, decoder):
    torch.manual_seed(0)
    model = build_trajectory_model(_params(encoder, decoder=decoder))
    contexts = []
    model.decoder.register_forward_pre_hook(lambda module, args: contexts.append(args[0].shape))
    out = model(_batch())
    assert contexts == [(B, 101, 16)]
    assert out["mu"].shape == (B, 50, 3) and out["log_var"].shape == (B, 50, 3)
    assert out["log_var"].min() >= -10.0 and out["log_var"].max() <= 2.0
    assert set(out["embeddings"]) == {"text", "action"}
    for emb in out["embeddings"].values():
        assert emb.shape == (B, 16)
        torch.testing.assert_close(emb.norm(dim=-1), torch.ones(B))


@pytest.mark.parametrize("decoder", ["transformer", "lstm"])
def test_the_stop_head_ends_the_plan_at_its_first_step_under_one_half(decoder):
    """Without a stop head the plan runs all 50 steps; with one, ``plan`` ends it where the running
    probability first falls under 0.5."""
    torch.manual_seed(0)
    bare = build_trajectory_model(_params(decoder=decoder)).eval()
    with torch.no_grad():
        out, plan = bare(_batch()), bare.plan(_batch())
    assert out["running_logit"] is None and plan.stop.tolist() == [50, 50]
    model = build_trajectory_model(_params(decoder=decoder, stop_head=True)).eval()
    with torch.no_grad():
        model.decoder.running.weight.zero_()
        model.decoder.running.bias.fill_(-1.0)  # every step: not running
        assert model(_batch())["running_logit"].shape == (B, 50)
        assert model.plan(_batch()).stop.tolist() == [0, 0]
        model.decoder.running.bias.fill_(1.0)
        assert model.plan(_batch()).stop.tolist() == [50, 50]


def test_embeddings_follow_the_contrastive_pairs():
    model = build_trajectory_model(_params(contrastive_pairs={"depth-lidar": 1.0, "text-depth": 0.5}))
    assert model.action is None and "action" not in model.proj
    assert set(model(_batch())["embeddings"]) == {"depth", "lidar", "text"}


def test_log_var_is_clamped():
    model = build_trajectory_model(_params())
    with torch.no_grad():
        model.decoder.head.log_var.bias.fill_(50.0)
    assert model(_batch())["log_var"].max().item() == LOG_VAR_MAX


def test_queries_give_distinct_steps():
    model = build_trajectory_model(_params()).eval()
    with torch.no_grad():
        mu = model(_batch())["mu"]
    assert not torch.allclose(mu[:, 0], mu[:, 1])


@pytest.mark.parametrize("decoder", ["transformer", "lstm"])
@pytest.mark.parametrize("stop_head", [False, True])
def test_every_trainable_parameter_gets_a_gradient(decoder, stop_head):
    torch.manual_seed(0)
    model = build_trajectory_model(_params(decoder=decoder, stop_head=stop_head)).train()
    batch = _batch()
    out = model(batch)
    nll = gaussian_nll(out["mu"], out["log_var"], batch["actions"], batch["mask"])
    contrastive = contrastive_loss(out["embeddings"], {"text-action": 1.0}, model.logit_scale())
    stop = stop_loss(out["running_logit"], batch["mask"]) if stop_head else None
    total, _ = total_loss(nll, torch.zeros(()), contrastive, None, stop, w_t=1.0, w_coll=0.0, w_c=0.1, w_stop=1.0)
    total.backward()
    assert not [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]


def test_frozen_vision_accepts_precomputed_feature_maps():
    torch.manual_seed(0)
    model = build_trajectory_model(_params(freeze_vision=True)).train()
    assert not model.depth.backbone.training
    assert not any(p.requires_grad for p in model.depth.backbone.parameters())
    model.eval()
    batch = _batch()
    with torch.no_grad():
        expected = model(batch)
        cached = {k: v for k, v in batch.items() if k != "depth"}
        cached["depth_features"] = model.depth.feature_map(batch["depth"])
        got = model(cached)
    torch.testing.assert_close(got["mu"], expected["mu"])
    torch.testing.assert_close(got["log_var"], expected["log_var"])


@pytest.mark.parametrize("encoder", ["conv", "bilstm"])
def test_encoders_load_from_the_embedding_model(encoder):
    params = _params(encoder)
    torch.manual_seed(1)
    embedding = build_embedding_model(params)
    torch.manual_seed(2)
    trajectory = build_trajectory_model(params)
    trajectory.text(["stop"])  # fill the frozen-text cache, which loading must clear
    loaded = load_encoders_from_embedding(trajectory, embedding.state_dict())
    traj_state, emb_state = trajectory.state_dict(), embedding.state_dict()
    for prefix in ("text.backbone.", "text.norm.", "depth.backbone.", "depth.norm.", "lidar.rays.", "action.inp."):
        names = [k for k in traj_state if k.startswith(prefix)]
        assert names and set(names) <= set(loaded), prefix
    assert not [k for k in loaded if k.startswith(("proj.", "context.", "decoder."))]
    for k in loaded:
        torch.testing.assert_close(traj_state[k], emb_state[k])
    assert trajectory.text.cache == {}


def test_forward_and_losses_on_a_generated_batch(tiny_dataset):
    params = _params()
    split = load_split(tiny_dataset["split"] / "train", params.lidar.context)
    loader = BatchLoader(split, batch_size=4, shuffle=True)
    loader.set_epoch(0)
    batch = next(iter(loader))
    d, t = params.world, params.trajectory
    kinematics = {"dt": d.dt, "v_max": d.v_max, "w_max": d.w_max}
    torch.manual_seed(0)
    model = build_trajectory_model(params)
    out = model(batch)
    assert out["mu"].shape == batch["actions"].shape == (4, 50, 3)
    nll = gaussian_nll(out["mu"], out["log_var"], batch["actions"], batch["mask"])
    coll = collision_loss(
        out["mu"], batch["start"], batch["scene"], batch["mask"], **kinematics,
        robot_radius=d.robot_radius, margin=t.collision_margin, epsilon=t.collision_epsilon,
    )
    contrastive = contrastive_loss(out["embeddings"], t.contrastive_pairs, model.logit_scale(), batch["group"])
    assert all(torch.isfinite(x) for x in (nll, coll, contrastive)) and coll >= 0
    (nll + coll + contrastive).backward()
    # the expert's own commands keep the robot clear of every obstacle
    expert = execute(batch["actions"], batch["start"], d, mask=batch["mask"])
    clearance = path_clearance(expert, batch["scene"], params.world.collision_substeps)
    assert collision_free(clearance, d.robot_radius).all()
    embeddings = build_embedding_model(params)(batch)
    assert all(e.shape == (4, 16) for e in embeddings.values())


@pytest.mark.parametrize("decoder", ["transformer", "lstm"])
def test_queries_start_from_the_instruction(decoder):
    """The instruction reaches every query directly: the same scene with another
    instruction gives another plan, and the decoder receives the text token itself."""
    torch.manual_seed(0)
    model = build_trajectory_model(_params(decoder=decoder)).eval()
    batch = _batch()
    same_scene = {**batch, "instruction": ["stop", "stop"]}
    seen = []
    model.decoder.register_forward_pre_hook(lambda module, args: seen.append(args[1].shape))
    with torch.no_grad():
        a, b = model(batch)["mu"], model(same_scene)["mu"]
    assert seen == [(B, 1, 16), (B, 1, 16)]
    assert not torch.equal(a[0], b[0])  # "turn left ninety degrees" vs "stop"
    torch.testing.assert_close(a[1], b[1])  # "stop" in both
    if decoder == "transformer":  # every query starts from the text token itself
        assert (a[0] - b[0]).abs().max() > 1e-3


def _turn_batch(angles: list[int], g: torch.Generator) -> dict:
    """In-place turn samples (positive angle: left) over random perception, with the expert's commands."""
    from zstl.sim.kinematics import rollout
    from zstl.sim.instructions import angle_phrase

    import numpy as np

    rng = np.random.default_rng(int(torch.randint(0, 2**31, (1,), generator=g)))
    b, per_step = len(angles), (torch.pi / 2) * 0.1
    actions, mask = torch.zeros(b, 50, 3), torch.zeros(b, 50)
    for i, a in enumerate(angles):
        n = round(abs(a) * torch.pi / 180 / per_step + 0.5)  # steps, the last one fractional
        actions[i, :n, 2] = 1.0 if a > 0 else -1.0
        actions[i, n - 1, 2] *= abs(a) * torch.pi / 180 / per_step - (n - 1)
        mask[i, :n] = 1.0
    start = torch.zeros(b, 3)
    words = ["turn {} {}".format("left" if a > 0 else "right", angle_phrase(abs(a), rng)) for a in angles]
    return {
        "depth_features": torch.rand(b, 512, 7, 7, generator=g),
        "lidar": torch.rand(b, 51, 360, generator=g) * 2 - 1,
        "instruction": words,
        "actions": actions,
        "mask": mask,
        "start": start,
        "expert_poses": rollout(actions, start, dt=0.1, v_max=1.0, w_max=torch.pi / 2, mask=mask),
    }


def test_a_tiny_trained_model_turns_the_way_the_words_say():
    """Trained for seconds on turn samples, the model plans "turn left 90 degrees" and
    "turn right 90 degrees" on one scene as heading changes of opposite signs, left positive."""
    from zstl.sim.kinematics import rollout
    from zstl.training.losses import pose_loss

    torch.manual_seed(0)
    params = Params(
        text=TextConfig(model="tiny-random-bert"),
        lidar=LidarConfig(channels=4),
        trajectory=TrajectoryConfig(
            dim=32, heads=2, layers=2, ffn_dim=64, dropout=0.0, text_pathway="adapter", text_tokens=2, film=True,
            contrastive_pairs={}, freeze_vision=False, stop_head=False,
        ),
    )  # fmt: skip
    model = build_trajectory_model(params)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    g = torch.Generator().manual_seed(0)
    kin = {"dt": 0.1, "v_max": 1.0, "w_max": torch.pi / 2}
    for _ in range(120):
        angles = (torch.randint(1, 4, (12,), generator=g) * 45 * (torch.randint(0, 2, (12,), generator=g) * 2 - 1)).tolist()
        batch = _turn_batch(angles, g)
        mu, log_var, _ = model.plan(batch)
        nll = gaussian_nll(mu, log_var, batch["actions"], batch["mask"], beta=0.5)
        loss = nll + pose_loss(mu, batch["start"], batch["expert_poses"], batch["mask"], **kin)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    scene = _turn_batch([90, 90], g)  # one scene, both instructions
    scene = {**scene, "depth_features": scene["depth_features"][:1].expand(2, -1, -1, -1), "lidar": scene["lidar"][:1].expand(2, -1, -1)}
    scene["instruction"] = ["turn left 90 degrees", "turn right 90 degrees"]
    with torch.no_grad():
        mu = model.eval().plan(scene).mu
    heading = rollout(mu.clamp(-1, 1), scene["start"], mask=scene["mask"], **kin)[:, -1, 2]
    left, right = torch.rad2deg(heading).tolist()
    assert left > 45 and right < -45, (left, right)


def test_a_mixture_head_executes_its_highest_scoring_candidate():
    """``trajectory.modes: 3``: three candidate plans and their scores; ``mu`` and ``plan`` are the
    highest-scoring candidate's, whichever it is."""
    torch.manual_seed(0)
    model = build_trajectory_model(_params(modes=3, stop_head=True)).eval()
    with torch.no_grad():
        out = model(_batch())
        mixture = out["mixture"]
        assert mixture.mu.shape == (B, 3, 50, 3) and mixture.log_var.shape == (B, 3, 50, 3) and mixture.logits.shape == (B, 3)
        assert not torch.allclose(mixture.mu[:, 0], mixture.mu[:, 1])
        for mode in range(3):
            model.decoder.head.score.bias.copy_(torch.nn.functional.one_hot(torch.tensor(mode), 3) * 100.0)
            torch.testing.assert_close(model(_batch())["mu"], model(_batch())["mixture"].mu[:, mode])
            torch.testing.assert_close(model.plan(_batch()).mu, model(_batch())["mixture"].mu[:, mode])


def test_one_mode_is_the_single_gaussian_head():
    """``modes: 1`` is the single Gaussian head: no candidates in the output, and its four parameters."""
    torch.manual_seed(0)
    model = build_trajectory_model(_params())
    assert "mixture" not in model(_batch())
    assert {n for n in model.state_dict() if n.startswith("decoder.head.")} == {
        "decoder.head.mu.weight", "decoder.head.mu.bias", "decoder.head.log_var.weight", "decoder.head.log_var.bias",
    }  # fmt: skip


def test_mixtures_need_the_transformer_decoder():
    from zstl.config.fields import ConfigError

    with pytest.raises(ConfigError, match="modes"):
        TrajectoryConfig(modes=2, decoder="lstm")
