"""Inference: from what the robot senses and an instruction to an executed plan.

- ``policy``: observations to plans (the model, the blind baseline, the expert replayed);
- ``safety``: the LiDAR safety filter that screens a plan's candidates;
- ``scene_input``: reading and checking a scene file; ``plan_result``: the printed plan;
- ``predict``: ``zstl predict``, ``zstl.plan`` and the ``Planner`` they share;
- ``serving``: the MLflow model that serves the planner; ``registry``: logging and
  registering it (``zstl-planner``), with its ``model_card``.

May import ``core``, ``schema``, ``config``, ``tracking``, ``sim``, ``data``, ``models``,
``training`` and ``reporting``; never ``evaluation`` or ``stages``.
"""

DEFAULT_CHECKPOINT = "models/trajectory"  # the pipeline's trajectory model, from the repo root
