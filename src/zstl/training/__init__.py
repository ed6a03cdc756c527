"""Training, shared by ``train-embedding`` and ``train-trajectory``.

- ``batches``: the splits decoded once into tensors, and their seeded batches;
- ``losses``: Gaussian NLL, soft collision, pose, stop and symmetric InfoNCE (no state);
- ``objectives``: the loss of one batch for either model, from the params;
- ``distributed``: torchrun's process group, DDP wrapping and gathers;
- ``loop``: threads and seeds, AdamW and the warm-up cosine schedule, one pass of training
  or validation;
- ``job``: a stage's run: process set-up, the epochs, ``best.pt``/``last.pt``, resuming,
  the CSV and the MLflow run;
- ``mid_task``: training views from part-way along the expert's path;
- ``score_fit``: the mixture head's scores refit on the trained planner's frozen step states.

May import ``zstl.core``, ``zstl.schema``, ``zstl.config``, ``zstl.tracking``,
``zstl.sim``, ``zstl.data`` and ``zstl.models``.
"""
