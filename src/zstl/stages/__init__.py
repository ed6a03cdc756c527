"""Thin ``zstl <command>`` entry points: read params, call the library, write the outputs.

The pipeline's stages (``generate``, ``split``, ``train_embedding``, ``train_trajectory``,
``evaluate``, ``plot``), each run by one stage of ``dvc.yaml`` with every path it reads or
writes passed as an argument, and the other commands (``show``, ``check_params``,
``param_counts`` for ``zstl info``, ``bench``, ``reroot`` for ``zstl mlflow-reroot``).
May import any layer; nothing imports a stage but the CLI.
"""
