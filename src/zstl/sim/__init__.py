"""The procedural 2-D world: scenes, geometry, sensors, tasks and their experts, the robot.

- ``scene``: layouts and obstacles as primitives; ``scene_json`` their file format;
- ``geometry``: THE ray cast and signed distance (batched), clearance along a path;
- ``sensors``: LiDAR scans and depth rendering;
- ``kinematics``: THE unicycle rollout (batched, differentiable) and angle arithmetic;
- ``execution``: THE rule for which steps of a plan a robot executes, and where it stops;
- ``instructions`` / ``tasks`` / ``samples``: the eleven categories, their phrasings,
  their experts, and one generated sample;
- ``stored``: scenes rebuilt from a loaded dataset's rows (``scene_at``, ``scene_batch``).

May import ``zstl.core``, ``zstl.schema`` and ``zstl.config``.
"""
