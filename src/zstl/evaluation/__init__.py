"""Evaluation of the planning policies and of the embedding model.

- ``trajectory``: open-loop plans and their per-sample metrics (``score``) and summaries
  (``aggregate``), for the model, the model through the safety filter, the expert and
  the blind baseline.
- ``guards``: the safety filter as the evaluator applies it, from the robot's LiDAR or,
  privileged, from the true scene.
- ``closed_loop``: receding-horizon execution with fresh observations.
- ``embedding``: retrieval, cosine similarity and zero-shot classification.
- ``latency``: batch-1 CPU timings of planning and of the safety filter.
- ``loading``: the sets and models that evaluate reads; ``pipeline``: the whole evaluation;
  ``outputs``: its files, its MLflow logging and the planner's registration.
- ``summary``: the compact tables of ``metrics/*.json``.
- ``metrics``: the per-sample errors, rates, recall@K and calibration.
- ``stats``: the sampling uncertainty of rates: Wilson and bootstrap 95% intervals, and the
  paired comparison of two configurations on the same samples (bootstrap difference, exact
  McNemar test). Pure numpy, here because evaluation is its lowest user: the report only
  shows the intervals that evaluate writes into ``summary.json``.

May import every layer below it: core, schema, config, tracking, sim, data, models,
training, reporting and inference.
"""
