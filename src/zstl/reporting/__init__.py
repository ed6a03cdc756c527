"""Reporting: the plot stage's figures, report and tables, and ``zstl predict``'s plan figure.

- ``render``: drawing a scene, its LiDAR and paths (``zstl show``'s figure, PNG bytes);
- ``plots``: the figures of the report; ``cases``: which samples the galleries show;
- ``plan_figure``: ``zstl predict --png``;
- ``report`` with ``report_tables``, ``report_safety`` and ``report_embedding``: ``report.md``;
- ``tables``: the per-category CSV; ``vega_offline``: the offline ``dvc plots`` page;
- ``plot_files``: what the plot stage reads and writes, all at once.

May import ``zstl.core``, ``zstl.schema``, ``zstl.config``, ``zstl.tracking``, ``zstl.sim``,
``zstl.data``, ``zstl.models`` and ``zstl.training``.
"""
