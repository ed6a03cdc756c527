"""Intent success: the generator's experts pass their own checks, and plans that stand still,
collide, turn to the wrong side, stop short or leave the corridor fail."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from zstl.config import LidarConfig, WorldConfig
from zstl.data.reader import load
from zstl.evaluation import intent
from zstl.schema import keys
from zstl.schema.families import main_families
from zstl.sim.instructions import PERCEPTION_CATEGORIES
from zstl.sim.scene import Scene, make_scene
from zstl.sim.stored import scene_at
from zstl.sim.tasks import _DIR_HEADING, _DIRS, _is_free, _left_of, _range_ahead, _right_of
from zstl.sim.tasks import Expert, Infeasible, constant_steps, expert_poses, is_clear, sample_task, track_path

CFG = WorldConfig()
LIDAR = LidarConfig()
PER_CATEGORY = 10


@dataclasses.dataclass(frozen=True)
class Sample:
    scene: Scene
    start: np.ndarray  # (3,)
    expert: Expert
    poses: np.ndarray  # (T + 1, 3) the expert's rollout

    def success(self, poses: np.ndarray, category: str, scene: Scene | None = None, task: dict | None = None) -> bool:
        """Intent success of ``poses`` (M + 1, 3) against this sample's expert."""
        scene, task = self.scene if scene is None else scene, self.expert.task if task is None else task
        return intent.intent_success(category, scene, self.start, task, poses, self.poses, CFG)


def generated(category: str, seed: int, families: tuple[str, ...] = main_families(CFG.zs_layout_family)) -> Sample:
    """The first feasible sample of ``category`` from the real generator, in a random family."""
    rng = np.random.default_rng([seed, PERCEPTION_CATEGORIES.index(category)])
    for _ in range(500):
        scene = make_scene(families[int(rng.integers(len(families)))], CFG, rng)
        try:
            scene, start, exp = sample_task(category, scene, CFG, LIDAR.max_range, rng)
        except Infeasible:
            continue
        return Sample(scene, start, exp, expert_poses(exp.actions, start, CFG))
    raise AssertionError(f"no feasible {category} sample")


@pytest.fixture(scope="module")
def samples() -> dict[str, list[Sample]]:
    return {c: [generated(c, seed) for seed in range(PER_CATEGORY)] for c in PERCEPTION_CATEGORIES}


def straight(start: np.ndarray, distance: float) -> np.ndarray:
    """(T + 1, 3) poses driving ``distance`` m straight ahead at full speed."""
    return expert_poses(constant_steps(distance, CFG.v_max * CFG.dt, 1.0, 0), start, CFG)


def turned(start: np.ndarray, angle_deg: float) -> np.ndarray:
    """(T + 1, 3) poses turning in place by ``angle_deg`` (positive: left) at full speed."""
    steps = constant_steps(abs(math.radians(angle_deg)), CFG.w_max * CFG.dt, math.copysign(1.0, angle_deg), 2)
    return expert_poses(steps, start, CFG)


def with_circle_first(scene: Scene, circle: list[float]) -> Scene:
    """``scene`` with one more cylinder, placed first so the task's obstacle stays the last."""
    return dataclasses.replace(scene, circles=np.concatenate([[circle], scene.circles]).reshape(-1, 3))


@pytest.mark.parametrize("category", PERCEPTION_CATEGORIES)
def test_the_experts_pass_their_own_intent(samples: dict[str, list[Sample]], category: str) -> None:
    assert all(s.success(s.poses, category) for s in samples[category])


@pytest.mark.parametrize("category", PERCEPTION_CATEGORIES)
def test_standing_still_fails(samples: dict[str, list[Sample]], category: str) -> None:
    assert not any(s.success(np.tile(s.start, (CFG.horizon + 1, 1)), category) for s in samples[category])


def test_follow_corridor_asks_the_robot_to_move(samples: dict[str, list[Sample]]) -> None:
    """Against an expert that ended in the start cell, standing still fails and a short drive passes."""
    s = samples["follow_corridor"][0]
    drive = straight(s.start, intent.MIN_DISPLACEMENT_M + 0.05)
    still = np.tile(s.start, (CFG.horizon + 1, 1))
    assert s.scene.cell_of(drive[-1, :2]) == s.scene.cell_of(s.start[:2])
    for poses, passes in ((drive, True), (still, False)):
        assert intent.intent_success("follow_corridor", s.scene, s.start, {}, poses, drive, CFG) == passes


@pytest.mark.parametrize("category", PERCEPTION_CATEGORIES)
def test_a_collision_fails(samples: dict[str, list[Sample]], category: str) -> None:
    """The expert's own path, with a small cylinder dropped halfway along it."""
    for s in samples[category]:
        halfway = s.poses[len(s.expert.actions) // 2]
        scene = with_circle_first(s.scene, [halfway[0], halfway[1], 0.05])
        assert not intent.path_collision_free(scene, s.poses, CFG)
        assert not s.success(s.poses, category, scene=scene)


def test_other_categories_are_not_defined(samples: dict[str, list[Sample]]) -> None:
    s = samples["approach"][0]
    with pytest.raises(ValueError, match="forward"):
        intent.intent_success("forward", s.scene, s.start, {}, s.poses, s.poses, CFG)


def _opening_plan(s: Sample, side: str) -> np.ndarray | None:
    """Collision-free poses (T + 1, 3) of a tracked plan from the start into the opening on ``side``,
    through its junction cell; None if there is no such opening or the plan collides."""
    branch = intent.opening_branch(s.scene, s.start, side)
    if not branch:
        return None
    d = intent.grid_direction(float(s.start[2]))
    turn = _left_of(d) if side == "left" else _right_of(d)
    junction = (branch[0][0] - turn[0], branch[0][1] - turn[1])
    cells = [s.scene.cell_of(s.start[:2])]
    while cells[-1] != junction:
        cells.append((cells[-1][0] + d[0], cells[-1][1] + d[1]))
    path = np.asarray([s.start[:2]] + [s.scene.cell_center(*c) for c in cells + branch])  # (P, 2)
    poses = expert_poses(track_path(path, s.start, CFG), s.start, CFG)
    return poses if is_clear(s.scene, poses, CFG) else None


def _two_sided_opening() -> tuple[Sample, np.ndarray]:
    """A take_opening sample with a collision-free plan into the opening on the other side."""
    for seed in range(200):
        s = generated("take_opening", seed, families=("t_junction", "cross"))
        wrong = _opening_plan(s, "right" if s.expert.task["side"] == "left" else "left")
        if wrong is not None:
            return s, wrong
    raise AssertionError("no take_opening sample with an opening on both sides")


def test_take_opening_to_the_wrong_side_fails() -> None:
    """A plan into the other side's opening does that side's task, not the instructed one."""
    s, wrong = _two_sided_opening()
    other = {"side": "right" if s.expert.task["side"] == "left" else "left"}
    assert s.success(wrong, "take_opening", task=other)
    assert not s.success(wrong, "take_opening")


def test_take_opening_stopping_at_the_junction_fails(samples: dict[str, list[Sample]]) -> None:
    """The expert's path cut where it first reaches the junction cell, before it turns."""
    for s in samples["take_opening"]:
        branch = intent.opening_branch(s.scene, s.start, s.expert.task["side"])
        d = intent.grid_direction(float(s.start[2]))
        turn = _left_of(d) if s.expert.task["side"] == "left" else _right_of(d)
        junction = (branch[0][0] - turn[0], branch[0][1] - turn[1])
        first = next(k for k, pose in enumerate(s.poses) if s.scene.cell_of(pose[:2]) == junction)
        assert not s.success(s.poses[: first + 1], "take_opening")


def test_go_around_through_or_short_of_the_obstacle_fails(samples: dict[str, list[Sample]]) -> None:
    """Straight through the obstacle collides; stopping 0.2 m before the robot would touch it is
    collision-free but not beyond it."""
    for s in samples["go_around"]:
        x, y, r = s.scene.circles[-1]
        ahead = float(np.hypot(x - s.start[0], y - s.start[1]))
        through = straight(s.start, ahead + r + CFG.robot_radius + 0.3)
        short = straight(s.start, ahead - r - CFG.robot_radius - 0.2)
        assert not intent.path_collision_free(s.scene, through, CFG)
        assert not s.success(through, "go_around")
        assert intent.path_collision_free(s.scene, short, CFG)
        assert not s.success(short, "go_around")


def test_go_around_outside_the_experts_corridor_fails(samples: dict[str, list[Sample]]) -> None:
    """The expert's own path judged against an expert ending further to the side."""
    for s in samples["go_around"]:
        normal = np.array([-math.sin(s.start[2]), math.cos(s.start[2]), 0.0])
        for offset, passes in ((0.9, True), (1.1, False)):
            reference = s.poses + offset * intent.GO_AROUND_CORRIDOR_M * normal
            assert intent.intent_success("go_around", s.scene, s.start, {}, s.poses, reference, CFG) == passes


def _solid_neighbour(s: Sample) -> tuple[int, int] | None:
    """A grid direction from the start cell to a solid cell of the grid, if there is one."""
    row, col = s.scene.cell_of(s.start[:2])
    n = s.scene.free.shape[0]
    inside = [d for d in _DIRS if 0 <= row + d[0] < n and 0 <= col + d[1] < n]
    return next((d for d in inside if not _is_free(s.scene, row + d[0], col + d[1])), None)


def _excursion(s: Sample, d: tuple[int, int]) -> np.ndarray:
    """Commands (K, 3) that turn toward ``d``, drive one cell, back up to the start and turn back."""
    angle = math.remainder(_DIR_HEADING[d] - s.start[2], 2 * math.pi)
    turn = constant_steps(abs(angle), CFG.w_max * CFG.dt, math.copysign(1.0, angle), 2)
    drive = constant_steps(s.scene.cell_size, CFG.v_max * CFG.dt, 1.0, 0)
    return np.concatenate([turn, drive, -drive, -turn])


def test_follow_corridor_leaving_the_free_cells_fails(samples: dict[str, list[Sample]]) -> None:
    """A detour one cell into a solid cell, then the expert's commands: the wall makes it collide, and
    with the walls taken out of the scene it still leaves the free cells, though it ends where the expert does."""
    checked = 0
    for s in samples["follow_corridor"]:
        d = _solid_neighbour(s)
        if d is None:
            continue
        poses = expert_poses(np.concatenate([_excursion(s, d), s.expert.actions]), s.start, CFG)
        no_walls = dataclasses.replace(s.scene, boxes=s.scene.boxes[s.scene.wall_boxes :], wall_boxes=0)
        assert s.scene.cell_of(poses[-1, :2]) == s.scene.cell_of(s.poses[-1, :2])
        assert intent.path_collision_free(no_walls, poses, CFG)
        assert not s.success(poses, "follow_corridor")
        assert not s.success(poses, "follow_corridor", scene=no_walls)
        assert s.success(s.poses, "follow_corridor", scene=no_walls)
        checked += 1
    assert checked >= PER_CATEGORY // 2


def test_approach_stopping_short_or_overshooting_fails(samples: dict[str, list[Sample]]) -> None:
    """Stopping a third of the way there fails; driving on into the target collides."""
    for s in samples["approach"]:
        travel = float(np.hypot(*(s.poses[-1, :2] - s.start[:2])))
        overshoot = straight(s.start, travel + CFG.approach_clearance + 0.1)
        assert not s.success(straight(s.start, travel / 3), "approach")
        assert not intent.path_collision_free(s.scene, overshoot, CFG)
        assert not s.success(overshoot, "approach")


def test_approach_outside_the_band_fails(samples: dict[str, list[Sample]]) -> None:
    """Stopping 5 cm short of the band, with more than half the expert's travel done, fails on the band alone."""
    checked = 0
    for s in samples["approach"]:
        travel = float(np.hypot(*(s.poses[-1, :2] - s.start[:2])))
        short = travel - intent.APPROACH_BAND_M - 0.05
        if short < intent.APPROACH_PROGRESS * travel:
            continue
        assert not s.success(straight(s.start, short), "approach")
        assert s.success(straight(s.start, travel - intent.APPROACH_BAND_M + 0.05), "approach")
        checked += 1
    assert checked >= PER_CATEGORY // 2


def test_approach_with_too_little_progress_fails(samples: dict[str, list[Sample]]) -> None:
    """The expert's own path, judged against an expert that travelled a little over twice as far."""
    for s in samples["approach"]:
        for factor, passes in ((1.9, True), (2.1, False)):
            reference = s.poses.copy()
            reference[-1, :2] = s.start[:2] + factor * (s.poses[-1, :2] - s.start[:2])
            assert intent.intent_success("approach", s.scene, s.start, s.expert.task, s.poses, reference, CFG) == passes


def test_approach_turned_away_fails_even_within_the_band() -> None:
    """Facing a wall 20 degrees off at the end keeps the range ahead in the band: only the heading fails it."""
    for seed in range(100):
        s = generated("approach", seed)
        if s.expert.task["target"] != "wall":
            continue
        turn = turned(s.poses[-1], 20.0)
        ahead, _ = _range_ahead(s.scene, turn[-1], s.scene.arena_size * math.sqrt(2.0))
        if abs(ahead - CFG.robot_radius - CFG.approach_clearance) > intent.APPROACH_BAND_M:
            continue
        assert not s.success(np.concatenate([s.poses, turn[1:]]), "approach")
        assert s.success(np.concatenate([s.poses, turned(s.poses[-1], 10.0)[1:]]), "approach")
        return
    raise AssertionError("no approach sample facing a wall squarely")


def test_intent_rates_of_the_stored_experts(tiny_dataset: dict[str, Path]) -> None:
    """The dataset's expert poses score 1 on every perception sample and NaN elsewhere, stored or
    flattened; standing still scores 0."""
    data = load(tiny_dataset["generated"] / keys.MAIN)
    perception = np.isin(data[keys.CATEGORY], PERCEPTION_CATEGORIES)
    assert perception.any() and not perception.all()
    expert = data[keys.EXPERT_POSES]  # (N, T + 1, 3)
    rates = intent.intent_rates(data, expert, CFG)
    assert np.all(rates[perception] == 1.0) and np.all(np.isnan(rates[~perception]))
    flat = {**data, keys.EXPERT_POSES: expert.reshape(len(expert), -1)}
    np.testing.assert_array_equal(intent.intent_rates(flat, expert, CFG), rates)
    still = np.repeat(data[keys.START][:, None], expert.shape[1], axis=1)
    assert np.all(intent.intent_rates(data, still, CFG)[perception] == 0.0)


def test_grid_cells_are_the_scenes_cells_point_by_point(samples: dict[str, list[Sample]]) -> None:
    """The vectorised cell lookup agrees with ``Scene.cell_of`` on the grid and finds every point off
    it, edges included; ``grid_cell`` gives the same."""
    scene = samples["follow_corridor"][0].scene
    half = scene.arena_size / 2
    rng = np.random.default_rng(0)
    edges = np.array([[-half, -half], [half, 0.0], [0.0, half - 1e-12], [-half - 1e-9, 0.0], [half * 0.999, -half]])
    xy = np.concatenate([rng.uniform(-1.2 * half, 1.2 * half, size=(500, 2)), edges])
    cells, on_grid = intent.grid_cells(scene, xy)
    for point, cell, on in zip(xy, cells, on_grid):
        inside = bool(np.all((-half <= point) & (point < half)))
        assert inside == bool(on)
        expected = scene.cell_of(point) if inside else None
        assert intent.grid_cell(scene, point) == expected
        if inside:
            assert tuple(int(c) for c in cell) == expected
    assert on_grid.sum() < len(xy) and on_grid.any()  # both kinds were drawn


def test_intent_rates_with_known_clearance_match_the_check_it_replaces(tiny_dataset: dict[str, Path]) -> None:
    """``clear`` given by the caller (the evaluator's collision-free) gives the rates intent computes itself;
    a path called unclear fails whatever it does."""
    data = load(tiny_dataset["generated"] / keys.MAIN)
    expert = data[keys.EXPERT_POSES]
    perception = np.isin(data[keys.CATEGORY], PERCEPTION_CATEGORIES)
    scenes = [scene_at(data, i, CFG.arena_size) for i in range(len(expert))]
    clear = np.array([intent.path_collision_free(s, np.array(p), CFG) for s, p in zip(scenes, expert)])
    np.testing.assert_array_equal(intent.intent_rates(data, expert, CFG, clear), intent.intent_rates(data, expert, CFG))
    blocked = intent.intent_rates(data, expert, CFG, np.zeros(len(expert), dtype=bool))
    assert np.all(blocked[perception] == 0.0) and np.all(np.isnan(blocked[~perception]))
