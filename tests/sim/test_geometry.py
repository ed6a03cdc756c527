import math

import numpy as np
import torch

from zstl.sim.geometry import SceneBatch, raycast, sdf


def one(segments=(), boxes=(), circles=()):
    return SceneBatch.from_arrays(
        [np.asarray(segments, float).reshape(-1, 4)],
        [np.asarray(boxes, float).reshape(-1, 5)],
        [np.asarray(circles, float).reshape(-1, 3)],
        dtype=torch.float64,
    )


def cast(scene, origin, angle, max_range=10.0):
    t, idx = raycast(scene, torch.tensor([[origin]], dtype=torch.float64), torch.tensor([[angle]], dtype=torch.float64), max_range)
    return t.item(), idx.item()


def test_wall_two_metres_ahead_reads_two_metres():
    scene = one(segments=[[2.0, -1.0, 2.0, 1.0]])
    assert abs(cast(scene, [0.0, 0.0], 0.0)[0] - 2.0) < 1e-9
    assert abs(cast(scene, [0.0, 0.0], math.atan2(1, 2))[0] - math.hypot(2, 1)) < 1e-9
    assert cast(scene, [0.0, 0.0], math.pi) == (10.0, -1)


def test_box_and_circle_hits_and_inside():
    scene = one(boxes=[[3.0, 0.0, 0.5, 1.0, 0.0]], circles=[[0.0, 4.0, 1.0]])
    assert abs(cast(scene, [0.0, 0.0], 0.0)[0] - 2.5) < 1e-9
    assert abs(cast(scene, [0.0, 0.0], math.pi / 2)[0] - 3.0) < 1e-9
    assert cast(scene, [3.0, 0.0], 1.0)[0] == 0.0  # origin inside the box
    rotated = one(boxes=[[3.0, 0.0, 0.5, 0.5, math.pi / 4]])
    assert abs(cast(rotated, [0.0, 0.0], 0.0)[0] - (3.0 - 0.5 * math.sqrt(2))) < 1e-9


def test_raycast_reports_nearest_primitive_index():
    scene = one(segments=[[5.0, -1, 5.0, 1]], boxes=[[3.0, 0.0, 0.2, 0.2, 0.0]], circles=[[1.0, 0.0, 0.1]])
    t, idx = cast(scene, [0.0, 0.0], 0.0)
    assert abs(t - 0.9) < 1e-9 and idx == 2  # segments (1 slot), boxes (1 slot), then circle


def _brute_force(points, segments, boxes, circles, n=4000):
    """Distance to densely sampled outlines, with the sign from point-in-shape tests."""
    outline, inside = [], np.zeros(len(points), bool)
    s = np.linspace(0, 1, n)[:, None]
    for x1, y1, x2, y2 in segments:
        outline.append(np.array([x1, y1]) + s * np.array([x2 - x1, y2 - y1]))
    for cx, cy, hx, hy, yaw in boxes:
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
        for a, b in zip(corners[:-1], corners[1:]):
            outline.append((a + s * (b - a)) @ rot.T + [cx, cy])
        local = (points - [cx, cy]) @ rot
        inside |= (np.abs(local[:, 0]) < hx) & (np.abs(local[:, 1]) < hy)
    for cx, cy, r in circles:
        a = np.linspace(0, 2 * np.pi, n)
        outline.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], 1))
        inside |= np.hypot(points[:, 0] - cx, points[:, 1] - cy) < r
    outline = np.concatenate(outline)
    d = np.sqrt(((points[:, None] - outline[None]) ** 2).sum(-1)).min(1)
    return np.where(inside, -d, d)


def test_sdf_matches_brute_force():
    rng = np.random.default_rng(0)
    segments = [[-4, -4, 4, -4], [4, -4, 4, 4]]
    boxes = [[1.0, 1.0, 0.8, 0.3, 0.6], [-2.0, 0.5, 0.4, 1.2, 0.0]]
    circles = [[0.5, -2.0, 0.7]]
    points = rng.uniform(-4, 4, size=(300, 2))
    expected = _brute_force(points, segments, boxes, circles)
    got = sdf(one(segments, boxes, circles), torch.tensor(points[None])).numpy()[0]
    assert np.max(np.abs(got - expected)) < 5e-3
    assert (got < 0).sum() > 5  # some points really are inside


def test_padded_batch_equals_single_scenes():
    a = ([[0, 0, 1, 0]], [[2, 2, 0.5, 0.5, 0.3]], [])
    b = ([], [], [[0, 0, 1.0], [3, 3, 0.5]])
    batch = SceneBatch.from_arrays(
        [np.asarray(a[0], float).reshape(-1, 4), np.asarray(b[0], float).reshape(-1, 4)],
        [np.asarray(a[1], float).reshape(-1, 5), np.asarray(b[1], float).reshape(-1, 5)],
        [np.asarray(a[2], float).reshape(-1, 3), np.asarray(b[2], float).reshape(-1, 3)],
        dtype=torch.float64,
    )
    pts = torch.tensor(np.random.default_rng(1).uniform(-1, 4, size=(2, 7, 5, 2)))
    d = sdf(batch, pts)
    assert d.shape == (2, 7, 5)
    torch.testing.assert_close(d[0], sdf(one(*a), pts[:1])[0])
    torch.testing.assert_close(d[1], sdf(one(*b), pts[1:])[0])


def test_sdf_is_differentiable():
    scene = one(circles=[[0.0, 0.0, 1.0]])
    p = torch.tensor([[[2.0, 0.0]]], dtype=torch.float64, requires_grad=True)
    sdf(scene, p).sum().backward()
    torch.testing.assert_close(p.grad, torch.tensor([[[1.0, 0.0]]], dtype=torch.float64))


def test_fans_cast_the_bits_of_single_rays():
    """A fan's rays skip the primitives outside their angular windows; each single ray is
    tested against every primitive. Both give the same bits, the same primitive and ties."""
    from zstl.config import WorldConfig
    from zstl.sim.scene import make_scene

    rng = np.random.default_rng(2)
    for family in ("open_room", "t_junction", "s_turn"):
        scene = make_scene(family, WorldConfig(), rng, obstacles=6)
        poses = rng.uniform(-3.9, 3.9, size=(40, 3))
        poses[:3, :2] = scene.boxes[-1, :2]  # inside a box and on its edge
        poses[3, :2] = scene.boxes[-1, :2] + [scene.boxes[-1, 2], 0.0]
        angles = torch.tensor(poses[:, 2:3] + np.linspace(0, 2 * np.pi, 97, endpoint=False)[None], dtype=torch.float32)
        angles[1::2] = angles[1::2].flip(-1)  # fans whose angles are not in ascending order
        origins = torch.tensor(poses[:, :2], dtype=torch.float32)
        for max_range in (2.0, 8.0):
            t, index = raycast(scene.batch, origins[None], angles[None], max_range)
            singles = origins[:, None].expand(-1, angles.shape[1], -1).reshape(1, -1, 2)
            t1, index1 = raycast(scene.batch, singles, angles.reshape(1, -1), max_range)
            assert torch.equal(t.reshape(1, -1), t1) and torch.equal(index.reshape(1, -1), index1)
            assert (index1 >= 0).any() and ((index1 == -1).any() or max_range == 8.0)


def test_equal_hits_report_the_first_primitive():
    """Two boxes sharing an edge: a ray along it hits both at once, and the first box is reported,
    from a single ray and from a fan alike."""
    scene = SceneBatch.from_arrays(
        [np.zeros((0, 4))], [np.array([[2.0, 0.5, 0.5, 0.5, 0.0], [2.0, -0.5, 0.5, 0.5, 0.0]])], [np.zeros((0, 3))]
    )
    t, idx = raycast(scene, torch.zeros(1, 1, 2), torch.zeros(1, 1), 10.0)
    assert t.item() == 1.5 and idx.item() == 1  # slot 0 is the padded segment
    fan = torch.tensor(np.r_[np.linspace(-1.0, -0.005, 200), 0.0, np.linspace(0.005, 1.0, 200)], dtype=torch.float32)[None, None]
    origins = torch.zeros(1, 50, 2)
    t, idx = raycast(scene, origins, fan.expand(1, 50, -1).contiguous(), 10.0)
    assert (t[0, :, 200] == 1.5).all() and (idx[0, :, 200] == 1).all()
