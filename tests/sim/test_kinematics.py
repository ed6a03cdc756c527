import math

import numpy as np
import torch

from zstl.sim.kinematics import interpolate_positions, rollout, wrap_angle


def scalar_rollout(actions, start, dt, v_max, w_max):
    x, y, th = start
    poses = [(x, y, th)]
    for v, _, w in actions:
        x += v * v_max * math.cos(th) * dt
        y += v * v_max * math.sin(th) * dt
        th += w * w_max * dt
        poses.append((x, y, th))
    return poses


def test_rollout_matches_scalar_loop():
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(4, 50, 3, generator=gen, dtype=torch.float64) * 2 - 1
    start = torch.rand(4, 3, generator=gen, dtype=torch.float64)
    poses = rollout(actions, start, dt=0.1, v_max=1.0, w_max=1.5)
    assert poses.shape == (4, 51, 3)
    for b in range(4):
        ref = torch.tensor(scalar_rollout(actions[b].tolist(), start[b].tolist(), 0.1, 1.0, 1.5), dtype=torch.float64)
        torch.testing.assert_close(poses[b], ref)


def test_mask_executes_padded_steps_as_zero():
    actions = torch.ones(1, 10, 3)
    mask = torch.zeros(1, 10)
    mask[0, :4] = 1
    poses = rollout(actions, torch.zeros(1, 3), dt=0.1, v_max=1.0, w_max=1.0, mask=mask)
    torch.testing.assert_close(poses[0, 4:], poses[0, 4:5].expand(7, 3))
    assert not torch.allclose(poses[0, 3], poses[0, 4])


def test_straight_line_distance_and_gradient():
    actions = torch.zeros(1, 20, 3, requires_grad=True)
    with torch.no_grad():
        actions[..., 0] = 1.0
    poses = rollout(actions, torch.zeros(1, 3), dt=0.1, v_max=1.0, w_max=1.0)
    assert abs(poses[0, -1, 0].item() - 2.0) < 1e-6
    poses[0, -1, 0].backward()
    assert torch.all(actions.grad[0, :, 0] > 0)


def test_interpolation_is_exact_between_poses():
    actions = torch.tensor([[[1.0, 0, 0.5], [1.0, 0, -0.5]]])
    poses = rollout(actions, torch.zeros(1, 3), dt=0.1, v_max=1.0, w_max=1.0)
    pts = interpolate_positions(poses, 5)
    assert pts.shape == (1, 11, 2)
    torch.testing.assert_close(pts[0, ::5], poses[0, :, :2])
    torch.testing.assert_close(pts[0, 2], poses[0, 0, :2] + 0.4 * (poses[0, 1, :2] - poses[0, 0, :2]))


def test_wrap_angle_agrees_across_libraries_and_keeps_the_type():
    angles = np.array([0.0, 1.0, -1.0, math.pi, -math.pi, 3 * math.pi, 7.5, -12.25, 1e6])
    expected = np.array([math.atan2(math.sin(a), math.cos(a)) for a in angles])
    wrapped = wrap_angle(angles)
    assert isinstance(wrapped, np.ndarray) and np.all(np.abs(wrapped) <= math.pi)
    np.testing.assert_allclose(wrapped, expected, rtol=0, atol=1e-12)
    tensor = wrap_angle(torch.from_numpy(angles))
    assert tensor.dtype == torch.float64
    np.testing.assert_allclose(tensor.numpy(), expected, rtol=0, atol=1e-12)
    assert all(wrap_angle(float(a)) == e for a, e in zip(angles, expected))  # floats: math's own bits
    assert math.isclose(wrap_angle(2 * math.pi + 0.5), 0.5) and math.isclose(wrap_angle(0.5 - 2 * math.pi), 0.5)


def test_step_is_the_one_step_rollout_bit_for_bit():
    from zstl.sim.kinematics import step

    rng = np.random.default_rng(0)
    cases = [(rng.uniform(-4, 4, 3), rng.uniform(-1, 1, 3)) for _ in range(200)]
    cases += [(np.array([-0.0, -0.0, -0.0]), np.array([0.0, 0.0, -0.0])), (np.array([-0.0, 0.0, 3.0]), np.zeros(3))]
    for pose, action in cases:
        expected = rollout(torch.tensor(action[None]), torch.tensor(pose), dt=0.1, v_max=1.0, w_max=math.pi / 2)[-1].numpy()
        got = step(pose, action, dt=0.1, v_max=1.0, w_max=math.pi / 2)
        assert got.tobytes() == expected.tobytes()  # the bits, signed zeros included
