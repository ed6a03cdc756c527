import math

import numpy as np

from zstl.config import CameraConfig, WorldConfig
from zstl.sim.scene import Scene, outer_walls
from zstl.sim.sensors import denormalize_ranges, depth_image, lidar_scans

CFG = WorldConfig()


def wall_scene(distance: float) -> Scene:
    """The arena plus a wide wall box whose face is ``distance`` ahead of the origin along +x."""
    box = np.array([[distance + 0.5, 0.0, 0.5, 3.0, 0.0]])
    return Scene("open_room", outer_walls(8.0), box, np.zeros((0, 3)), 1, np.ones((4, 4), bool), 8.0)


def test_lidar_reads_wall_distance_and_normalises():
    scan = lidar_scans(wall_scene(2.0), np.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2]]), 360, 8.0)
    assert scan.shape == (2, 360) and scan.min() >= -1 and scan.max() <= 1
    ranges = denormalize_ranges(scan, 8.0)
    assert abs(ranges[0, 0] - 2.0) < 1e-4  # straight ahead
    assert abs(ranges[0, 90] - 4.0) < 1e-4  # left: the outer wall at y = 4
    assert abs(ranges[1, 270] - 2.0) < 1e-4  # turned left, the wall is now on the right


def test_near_objects_look_near_in_depth():
    cam = CameraConfig()
    near = depth_image(wall_scene(1.0), np.array([0.0, 0.0, 0.0]), cam)
    far = depth_image(wall_scene(3.0), np.array([0.0, 0.0, 0.0]), cam)
    assert near.shape == (224, 224) and 0 <= near.min() and near.max() <= 1
    row, col = 100, 112  # just above the horizon, centre column: the wall face
    assert abs(near[row, col] * cam.max_depth - 1.0) < 0.01
    assert abs(far[row, col] * cam.max_depth - 3.0) < 0.01
    assert near[row, col] < far[row, col]
    assert near[-1, col] < near[row, col]  # the floor right below the camera is nearest
    assert far[0, col] == 1.0  # above the wall top: nothing


def test_depth_left_of_image_is_robot_left():
    box = np.array([[1.5, 1.0, 0.2, 0.2, 0.0]])  # an obstacle ahead-left
    scene = Scene("open_room", outer_walls(8.0), box, np.zeros((0, 3)), 0, np.ones((4, 4), bool), 8.0)
    img = depth_image(scene, np.array([0.0, 0.0, 0.0]), CameraConfig())
    row = 115
    assert img[row, :112].min() < img[row, 112:].min()
