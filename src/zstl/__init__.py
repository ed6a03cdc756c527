"""zstl: an instruction-following trajectory planner, trained and evaluated by a DVC pipeline.

In Python, ``zstl.plan`` plans for one scene and one instruction, as ``zstl predict`` does::

    import zstl

    result = zstl.plan("my_scene.json", "take the next left")
    result["poses"]  # 51 [x, y, theta]: where the executed plan leads

Importing ``zstl`` is cheap: torch and the model load on the first plan.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from zstl.core import errors
from zstl.core.errors import UserError
from zstl.inference import DEFAULT_CHECKPOINT

if TYPE_CHECKING:
    from zstl.inference.predict import Planner

__all__ = ["DEFAULT_CHECKPOINT", "Planner", "UserError", "errors", "plan"]

def plan(
    scene: dict[str, Any] | str | os.PathLike,
    instruction: str,
    *,
    checkpoint: str | os.PathLike = DEFAULT_CHECKPOINT,
    safety: bool | None = None,
) -> dict[str, Any]:
    """Plan for ``scene`` and ``instruction`` with a trained model: what ``zstl predict`` prints.

    The same checks and steps as ``zstl predict --scene`` and the served model
    (``zstl.inference.predict.Planner``, also ``zstl.Planner``). The checkpoint is loaded on the first call and kept:
    later calls with the same checkpoint file reuse it, until the file is retrained.

    Args:
        scene: a scene dict, or the path of a scene JSON file, in the ``zstl predict --scene``
            format (the README's "Planning for your own scene"); a dict is checked as a file's
            contents are, and named "scene" in errors and in the result's ``source``.
        instruction: the instruction, in English words.
        checkpoint: a trajectory model directory (its ``best.pt``) or checkpoint file; relative
            to the working directory.
        safety: screen the plan with the safety filter; None: the checkpoint's ``safety.enabled``.

    Returns:
        The plan as ``zstl predict`` prints it: ``mu``, ``sigma``, ``plan_steps``, the executed
        ``commands`` and ``poses``, ``stop_step``, ``final_pose``, ``stopped``, ``min_clearance_m``,
        ``collision_free``, and the filter's ``filtered``, ``candidates_clear`` and ``fallback``.

    Raises:
        zstl.UserError: bad input (the scene, the instruction, the checkpoint), with the
            message ``zstl predict`` prints after ``error:``.
    """
    from zstl.inference.predict import cached_planner  # torch loads here, not on `import zstl`

    return cached_planner(checkpoint).plan(scene, instruction, safety=safety)


def __getattr__(name: str) -> Any:
    if name == "Planner":  # imported on first use, as plan's model
        from zstl.inference.predict import Planner

        return Planner
    raise AttributeError(f"module 'zstl' has no attribute {name!r}")
