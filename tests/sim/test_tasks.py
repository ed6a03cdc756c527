import math

import numpy as np
import pytest

from zstl.config import WorldConfig, LidarConfig
from zstl.sim.geometry import raycast
from zstl.sim.instructions import CATEGORIES
from zstl.sim.scene import make_scene
from zstl.sim.tasks import FORWARD_DISTANCES, HELD_OUT_ANGLES, HELD_OUT_DISTANCES, HELD_OUT_FTT_PAIRS, TURN_ANGLES
from zstl.sim.tasks import VALUE_CATEGORIES, Infeasible, _expert_open_loop, clearance, expert_poses, sample_task, task_values

CFG = WorldConfig()
LIDAR = LidarConfig()


def expert(category, seed=0, family="open_room", **match):
    """First feasible expert of ``category`` whose task parameters include ``match``."""
    rng = np.random.default_rng(seed)
    for _ in range(2000):
        scene = make_scene(family, CFG, rng)
        try:
            scene, start, exp = sample_task(category, scene, CFG, LIDAR.max_range, rng)
        except Infeasible:
            continue
        if all(exp.task.get(k) == v for k, v in match.items()):
            return scene, start, exp, expert_poses(exp.actions, start, CFG)
    raise AssertionError(f"no {category} sample with {match}")


def test_forward_two_metres_ends_two_metres_ahead():
    _, start, _, poses = expert("forward", distance=2.0)
    ahead = np.array([math.cos(start[2]), math.sin(start[2])])
    delta = poses[-1, :2] - start[:2]
    assert abs(delta @ ahead - 2.0) < 0.02
    assert abs(ahead[0] * delta[1] - ahead[1] * delta[0]) < 0.02


def test_backward_reverses():
    _, start, _, poses = expert("backward", distance=1.0)
    ahead = np.array([math.cos(start[2]), math.sin(start[2])])
    assert abs((poses[-1, :2] - start[:2]) @ ahead + 1.0) < 0.02


@pytest.mark.parametrize("category,angle,sign", [("turn_left", 90, 1), ("turn_right", 45, -1), ("turn_left", 130, 1), ("turn_right", 175, -1)])
def test_turns_end_at_the_angle(category, angle, sign):
    _, start, _, poses = expert(category, angle=angle)
    turned = math.degrees(poses[-1, 2] - start[2])
    assert abs(turned - sign * angle) < 2.0
    assert np.allclose(poses[:, :2], start[:2])


def test_turn_around_and_stop():
    _, start, _, poses = expert("turn_around")
    assert abs(math.degrees(poses[-1, 2] - start[2]) - 180) < 2.0
    _, start, exp, poses = expert("stop")
    assert len(exp.actions) == CFG.horizon and np.allclose(poses, start)


def test_forward_then_turn():
    _, start, _, poses = expert("forward_then_turn", distance=1.5, side="right")
    ahead = np.array([math.cos(start[2]), math.sin(start[2])])
    assert abs((poses[-1, :2] - start[:2]) @ ahead - 1.5) < 0.02
    assert abs(math.degrees(poses[-1, 2] - start[2]) + 90) < 2.0


def test_approach_stops_at_the_clearance():
    for seed in range(3):
        scene, start, _, poses = expert("approach", seed=seed)
        end = poses[-1]
        import torch

        t, _ = raycast(scene.batch, torch.tensor(end[None, None, :2]).float(), torch.tensor([[end[2]]]).float(), 8.0)
        assert abs(float(t) - (CFG.robot_radius + CFG.approach_clearance)) < 0.02


@pytest.mark.parametrize("category", CATEGORIES)
def test_experts_never_collide_and_stay_in_bounds(category):
    families = ("l_turn", "t_junction", "u_turn", "s_turn", "corridor", "open_room")
    if category == "take_opening":
        families = families[:4]  # a straight corridor and an open room have no openings
    for seed in range(4):
        scene, start, exp, poses = expert(category, seed=seed, family=families[seed % len(families)])
        assert 1 <= len(exp.actions) <= CFG.horizon
        assert np.all(np.abs(exp.actions) <= 1.0 + 1e-9)
        assert np.all(exp.actions[:, 1] == 0)
        assert clearance(scene, poses, CFG.collision_substeps) >= CFG.robot_radius


def test_take_opening_turns_to_the_requested_side():
    for side, sign in (("left", 1), ("right", -1)):
        _, start, _, poses = expert("take_opening", family="t_junction", side=side)
        turned = math.atan2(math.sin(poses[-1, 2] - start[2]), math.cos(poses[-1, 2] - start[2]))
        assert sign * turned > math.radians(45)


def test_follow_corridor_stays_in_free_cells():
    scene, _, _, poses = expert("follow_corridor", family="l_turn")
    for x, y, _ in poses:
        assert scene.free[scene.cell_of(np.array([x, y]))]



def test_the_grids_a_user_speaks_in():
    assert FORWARD_DISTANCES[0] == 0.3 and FORWARD_DISTANCES[-1] == 3.0 and len(FORWARD_DISTANCES) == 28
    assert TURN_ANGLES == tuple(range(15, 185, 5))
    assert 0 < len(HELD_OUT_DISTANCES) / len(FORWARD_DISTANCES) <= 0.15 and min(HELD_OUT_DISTANCES) < 1 < 2.5 < max(HELD_OUT_DISTANCES)
    assert 0 < len(HELD_OUT_ANGLES) / len(TURN_ANGLES) <= 0.15 and min(HELD_OUT_ANGLES) < 60 < 120 < max(HELD_OUT_ANGLES)


@pytest.mark.parametrize("category", VALUE_CATEGORIES)
def test_held_out_values_are_disjoint_from_the_seen_ones(category):
    seen, unseen = task_values(category, False), task_values(category, True)
    assert seen and unseen and not set(seen) & set(unseen)
    if category == "forward_then_turn":
        assert set(unseen) >= HELD_OUT_FTT_PAIRS
        for d, side in HELD_OUT_FTT_PAIRS:  # the distance is seen, only with the other side
            assert (d, "left" if side == "right" else "right") in seen


def test_values_are_drawn_uniformly():
    rng = np.random.default_rng(0)
    drawn = [_expert_open_loop("turn_left", CFG, rng).task["angle"] for _ in range(3100)]
    counts = np.array([drawn.count(a) for a in task_values("turn_left", False)])
    assert counts.min() > 60 and counts.max() < 145  # 100 expected per value
    assert not set(drawn) & HELD_OUT_ANGLES
    held = {_expert_open_loop("forward", CFG, rng, held_out=True).task["distance"] for _ in range(50)}
    assert held == HELD_OUT_DISTANCES
