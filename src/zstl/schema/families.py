"""The layout families of the procedural world, by name (``sim.scene`` draws them).

A leaf module: the config declares ``world.zs_layout_family`` as a ``LayoutFamily``
without importing the scene generator.
"""

from __future__ import annotations

import typing
from typing import Literal

LayoutFamily = Literal["open_room", "corridor", "l_turn", "u_turn", "s_turn", "t_junction", "cross"]
LAYOUT_FAMILIES: tuple[str, ...] = typing.get_args(LayoutFamily)


def main_families(held_out: str) -> tuple[str, ...]:
    """The families of the main set: all but the one held out for ``zs_layouts``."""
    return tuple(f for f in LAYOUT_FAMILIES if f != held_out)
