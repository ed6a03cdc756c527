"""The trajectory model's perception: a tiny model trained for seconds on ``go_around`` scenes,
each with its obstacle offset to one side of the straight path, passes unseen ones on the free
side, reading the side from its LiDAR scans alone."""

from __future__ import annotations

import numpy as np
import torch

from models.test_text_pathway import _params  # tests/ is on the path: pyproject.toml's pythonpath
from zstl.config import WorldConfig
from zstl.evaluation.intent import intent_success
from zstl.models.trajectory import build_trajectory_model
from zstl.sim.execution import execute_plan
from zstl.sim.samples import pad_actions
from zstl.sim.scene import Scene, outer_walls
from zstl.sim.sensors import lidar_scans
from zstl.sim.tasks import expert_poses, track_path
from zstl.training.losses import gaussian_nll, stop_loss

START = np.array([-2.0, 0.0, 0.0])  # heading +x: "left" is +y
RADIUS, LATERAL = 0.25, 0.2  # the obstacle's radius and its offset from the straight path, m
INSTRUCTION = "go around the obstacle ahead"


def _scene(distance: float, offset_side: float) -> Scene:
    """An open 8 m room with one cylinder ``distance`` ahead of ``START``, offset to the left
    (``offset_side`` +1) or the right (-1) of the straight path."""
    circle = [[START[0] + distance, offset_side * LATERAL, RADIUS]]
    return Scene("open_room", outer_walls(8.0), np.zeros((0, 5)), np.array(circle), 0, np.ones((4, 4), bool), 8.0)


def _demonstration(scene: Scene, free_side: float, world: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Commands (50, 3) and mask (50,) that pass the obstacle on ``free_side``, through the same
    waypoints as the generator's ``go_around`` expert: beside the obstacle, then back ahead."""
    center = scene.circles[-1, :2]
    ahead, left = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    offset = RADIUS + world.robot_radius + 0.3
    path = np.stack([START[:2], center - 0.6 * ahead + free_side * offset * left, center + free_side * offset * left,
                     center + 0.8 * ahead + free_side * offset * 0.5 * left, center + 2.0 * ahead])  # fmt: skip
    return pad_actions(track_path(path, START, world), world.horizon)


def _samples(distances: list[float], world: WorldConfig) -> tuple[list[Scene], dict]:
    """Both offsets at each distance: the scenes and their batch (LiDAR of a robot that stood still
    at ``START``, no depth information, the demonstrations as targets)."""
    scenes, scans, actions, masks, free_sides = [], [], [], [], []
    for distance in distances:
        for offset_side in (1.0, -1.0):
            scene = _scene(distance, offset_side)
            command, mask = _demonstration(scene, -offset_side, world)
            scenes.append(scene)
            scans.append(lidar_scans(scene, np.repeat(START[None], 51, axis=0), 360, 8.0))  # (51, 360)
            actions.append(command), masks.append(mask), free_sides.append(-offset_side)
    b = len(scenes)
    actions_t, start = torch.tensor(np.stack(actions), dtype=torch.float32), torch.tensor(START, dtype=torch.float32)
    batch = {
        "depth_features": torch.zeros(b, 512, 7, 7),
        "lidar": torch.tensor(np.stack(scans)),  # (B, 51, 360)
        "instruction": [INSTRUCTION] * b,
        "actions": actions_t,  # (B, 50, 3)
        "mask": torch.tensor(np.stack(masks), dtype=torch.float32),  # (B, 50)
        "start": start.expand(b, 3),
        "expert_poses": torch.tensor(expert_poses(np.stack(actions), np.repeat(START[None], b, 0), world),
                                     dtype=torch.float32),  # (B, 51, 3)  # fmt: skip
        "free_side": torch.tensor(free_sides),
    }
    return scenes, batch




def test_a_tiny_model_passes_an_offset_obstacle_on_the_free_side(one_thread):
    """Trained on obstacles 1.0-1.6 m ahead, offset 0.2 m to either side, a model with a stop head
    passes obstacles at distances it never saw on the side the obstacle leaves free: its executed
    path, ended at its own stop step, is beside the obstacle on that side, clear of it, and ends
    beyond it in the demonstration's corridor (the evaluator's ``go_around`` intent)."""
    steps, seed = 400, 0
    torch.manual_seed(seed)
    params = _params(dim=32, ffn_dim=64, dropout=0.0, text_tokens=2, film=True, stop_head=True)
    world = params.world
    model = build_trajectory_model(params)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1 - step / steps)
    _, train = _samples([1.0, 1.2, 1.4, 1.6], world)
    for _ in range(steps):
        out = model(train)
        # No pose term: over a few hundred steps it slows this tiny model's fit of the commands (at
        # 300 steps with it, the swerves stayed too shallow to clear the obstacle).
        nll = gaussian_nll(out["mu"], out["log_var"], train["actions"], train["mask"], beta=0.5)
        loss = nll + stop_loss(out["running_logit"], train["mask"])
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)  # as the training loop clips
        optimizer.step()
        schedule.step()
    scenes, held_out = _samples([1.1, 1.3, 1.5], world)
    with torch.no_grad():
        plan = model.eval().plan(held_out)
    poses = execute_plan(plan, held_out["start"], world)[1].double().numpy()  # (B, 51, 3)
    for scene, path, expert, free_side in zip(scenes, poses, held_out["expert_poses"].double().numpy(), held_out["free_side"]):
        beside = np.argmin(np.abs(path[:, 0] - scene.circles[-1, 0]))  # the step level with the obstacle
        lateral = path[beside, 1] - scene.circles[-1, 1]
        assert np.sign(lateral) == free_side and abs(lateral) > RADIUS + world.robot_radius, (free_side, lateral)
        assert intent_success("go_around", scene, START, {}, path, expert, world)
