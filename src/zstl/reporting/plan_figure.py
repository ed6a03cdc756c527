"""``zstl predict --png``: one plan drawn on its scene, beside the depth image the model saw."""

from __future__ import annotations

import numpy as np

from zstl.reporting.render import PREDICTED_COLOR, Figure, draw_band, draw_candidates, draw_path, draw_robot, draw_scene, plt
from zstl.sim.scene import Scene


def plan_figure(
    scene: Scene,
    approach: np.ndarray,
    poses: np.ndarray,
    cov: np.ndarray,
    depth: np.ndarray,
    instruction: str,
    radius: float,
    candidates: tuple[np.ndarray, np.ndarray] | None = None,
    stop_step: int | None = None,
) -> Figure:
    """The executed plan on the scene, beside the depth image the model saw.

    ``candidates``: the safety filter's candidate paths (K, T + 1, 3), mu's first, and which
    were clear (K,), drawn under the plan: clear in green, rejected greyed out; ``poses``
    is then what the filter executes, drawn beside mu's path. ``stop_step``: the step from
    which the robot stands still, marked on the executed path.
    """
    fig, (top, cam) = plt.subplots(1, 2, figsize=(10, 5))
    draw_scene(top, scene)
    mu_path = poses if candidates is None else candidates[0][0]
    if candidates is not None:
        draw_candidates(top, *candidates)
        draw_path(top, mu_path, "tab:red", "plan (mu)")
    draw_path(top, approach, "tab:gray", "approach")
    draw_band(top, mu_path, cov, PREDICTED_COLOR)
    draw_path(top, poses, PREDICTED_COLOR, "plan" if candidates is None else "executed", radius=radius)
    draw_robot(top, poses[0], radius, "black")
    if stop_step is not None:
        x, y = poses[stop_step, :2]
        top.plot([x], [y], marker="X", color="black", markersize=9, linestyle="none", label=f"stops (step {stop_step})")
    top.legend(loc="lower left", fontsize=7)
    top.set_title(f'"{instruction}"', fontsize=9)
    cam.imshow(depth, cmap="gray", vmin=0, vmax=1)
    cam.set_title("depth (near = dark)", fontsize=9)
    cam.axis("off")
    fig.tight_layout()
    return fig
