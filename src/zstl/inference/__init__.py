"""Inference: from what the robot senses and an instruction to an executed plan.

``policy`` turns observations into plans, ``safety`` screens them against the LiDAR,
``predict`` is ``zstl predict`` and ``zstl.plan``, ``serving`` the MLflow model and its
registration, ``model_card`` the card that documents it.

May import ``core``, ``schema``, ``config``, ``tracking``, ``sim``, ``data``, ``models``,
``training`` and ``reporting``; never ``evaluation`` or ``stages``.
"""

DEFAULT_CHECKPOINT = "models/trajectory"  # the pipeline's trajectory model, from the repo root
