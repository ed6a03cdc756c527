"""Typed, frozen configuration: one dataclass per section of ``params.yaml``, and its loader.

- ``fields``: the declared types, bounds and choices of values (``Bound``, ``Fixed``,
  ``Upto``, ...), their checks, and ``ConfigError``, which names the bad key;
- ``world``, ``encoders``, ``training``, ``evaluation``: the sections, by the stages that
  read them (the world and its dataset; the sensing encoders; the two training stages;
  evaluation and serving);
- ``params``: ``Params`` (all of params.yaml, every default its committed value),
  ``load_params`` and the strict YAML reading, ``params_from_checkpoint``.

May import nothing of zstl but ``zstl.core`` and ``zstl.schema``.
"""

from zstl.config.encoders import LidarConfig, TextConfig, VisionConfig
from zstl.config.evaluation import EvaluateConfig, PlotConfig, PredictConfig, SafetyConfig
from zstl.config.fields import (
    Bound,
    ConfigError,
    Count,
    Dropout,
    Fixed,
    Fraction,
    ModalityPair,
    NonEmpty,
    NonNegative,
    NonNegativeInt,
    PairWeights,
    Positive,
    Seed,
    Upto,
)
from zstl.config.params import (
    ADDED_SETTINGS,
    MAX_PARAMS_BYTES,
    Params,
    load_params,
    params_from_checkpoint,
    params_from_dict,
    to_dict,
)
from zstl.config.training import EmbeddingConfig, OptimConfig, TrajectoryConfig
from zstl.config.world import CameraConfig, SplitConfig, WorldConfig

__all__ = [
    "ADDED_SETTINGS",
    "MAX_PARAMS_BYTES",
    "Bound",
    "CameraConfig",
    "ConfigError",
    "Count",
    "Dropout",
    "EmbeddingConfig",
    "EvaluateConfig",
    "Fixed",
    "Fraction",
    "LidarConfig",
    "ModalityPair",
    "NonEmpty",
    "NonNegative",
    "NonNegativeInt",
    "OptimConfig",
    "PairWeights",
    "Params",
    "PlotConfig",
    "Positive",
    "PredictConfig",
    "SafetyConfig",
    "Seed",
    "SplitConfig",
    "TextConfig",
    "TrajectoryConfig",
    "Upto",
    "VisionConfig",
    "WorldConfig",
    "load_params",
    "params_from_checkpoint",
    "params_from_dict",
    "to_dict",
]
