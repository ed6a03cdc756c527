import numpy as np
import pytest
import torch

from zstl.config import WorldConfig
from zstl.sim.geometry import sdf
from zstl.schema.families import LAYOUT_FAMILIES
from zstl.sim.scene import make_scene

CFG = WorldConfig()


@pytest.mark.parametrize("family", LAYOUT_FAMILIES)
def test_layouts_are_closed_and_free_cells_are_free(family):
    scene = make_scene(family, CFG, np.random.default_rng(3), obstacles=0)
    assert scene.family == family
    assert len(scene.segments) == 4
    centres = np.array([scene.cell_center(r, c) for r, c in np.argwhere(scene.free)])
    solid = np.array([scene.cell_center(r, c) for r, c in np.argwhere(~scene.free)]).reshape(-1, 2)
    d_free = sdf(scene.batch, torch.tensor(centres[None]).float())[0]
    assert torch.all(d_free > 0.5)
    if len(solid):
        assert torch.all(sdf(scene.batch, torch.tensor(solid[None]).float())[0] < 0)
    if family != "open_room":
        assert (~scene.free).any()


def test_corridor_families_need_turns():
    rng = np.random.default_rng(0)
    for family in ("l_turn", "u_turn", "s_turn"):
        free = make_scene(family, CFG, rng).free
        assert free.any(axis=0).sum() > 1 and free.any(axis=1).sum() > 1


def test_same_rng_same_scene():
    a = make_scene("t_junction", CFG, np.random.default_rng(7))
    b = make_scene("t_junction", CFG, np.random.default_rng(7))
    assert np.array_equal(a.boxes, b.boxes) and np.array_equal(a.circles, b.circles)
