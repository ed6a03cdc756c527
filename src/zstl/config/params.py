"""All of ``params.yaml`` as one frozen ``Params``, and its strict reading.

``load_params`` reads the file strictly (a duplicate key is an error, ``1e-4`` is a
number) and ``params_from_dict`` builds and checks every section (``zstl.config.fields``).
A params file gives every key. Every default is the committed ``params.yaml`` value, so
``Params()`` is the pipeline's configuration and code and tests that build a section
directly state only what they change.

Adding a section: write a frozen dataclass of declared fields (with an ``Args:``
docstring), add one line ``name: NameConfig = field(default_factory=NameConfig)``
to ``Params``, and give the section, every key of it with its default, in ``params.yaml``.
Checkpoints record the params they were trained with and ``zstl.models.checkpoint`` reads
them back with ``params_from_checkpoint``, so a checkpoint saved before the section existed
lacks it.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from zstl.config.encoders import LidarConfig, TextConfig, VisionConfig
from zstl.config.evaluation import EvaluateConfig, PlotConfig, PredictConfig, SafetyConfig
from zstl.config.fields import ConfigError, NonNegative, Positive, Seed, build_section, require
from zstl.config.training import EmbeddingConfig, TrajectoryConfig
from zstl.config.world import SplitConfig, WorldConfig
from zstl.core.errors import UserError
from zstl.core.inputs import read_text

MAX_PARAMS_BYTES = 1 << 20  # params.yaml is ~10 KB


@dataclass(frozen=True)
class Params:
    """All of params.yaml. Loss weights and the seed are top-level keys."""

    seed: Seed = 0
    w_t: NonNegative = 1.0
    w_coll: NonNegative = 2.1
    w_c: NonNegative = 0.1
    w_pose: NonNegative = 1.0
    w_stop: NonNegative = 3.0
    w_mode: NonNegative = 1.0
    tau: Positive = 0.07
    world: WorldConfig = field(default_factory=WorldConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    text: TextConfig = field(default_factory=TextConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    plot: PlotConfig = field(default_factory=PlotConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    predict: PredictConfig = field(default_factory=PredictConfig)


def params_from_dict(raw: dict[str, Any]) -> Params:
    """Build and validate ``Params`` from a parsed params.yaml mapping."""
    require(isinstance(raw, dict), "params must be a mapping at the top level")
    return build_section(Params, raw)


# Settings added after checkpoints were first written, with the values that reproduce what a
# checkpoint without them was trained with (no stopping supervision, no stop head, no numeral
# or sentence tokens, a linear stop head, the top-level seed).
ADDED_SETTINGS: dict[tuple[str, ...], Any] = {
    ("w_stop",): 0.0,
    ("trajectory", "supervise_padding"): False,
    ("trajectory", "stop_head"): False,
    ("evaluate", "max_steps"): EvaluateConfig.max_steps,
    ("evaluate", "stop_speed"): EvaluateConfig.stop_speed,
    ("evaluate", "stopped_steps"): EvaluateConfig.stopped_steps,
    ("evaluate", "stop_tolerance_steps"): EvaluateConfig.stop_tolerance_steps,
    ("evaluate", "replan_horizon"): "receding",
    ("trajectory", "numeral_tokens"): 0,
    ("trajectory", "sentence_token"): False,
    ("trajectory", "text_noise"): 0.0,
    ("trajectory", "token_dropout"): 0.0,
    ("trajectory", "stop_progress"): False,
    ("trajectory", "stop_length"): False,
    ("trajectory", "stop_count"): False,
    ("trajectory", "mid_task"): 0.0,
    ("trajectory", "mid_task_categories"): "perception",
    ("world", "uniform_values"): False,
    ("embedding", "seed"): None,
    ("trajectory", "seed"): None,
    ("trajectory", "modes"): 1,
    ("trajectory", "mode_spread"): 0.0,
    ("trajectory", "mode_margin"): 0.0,
    ("trajectory", "score_fit_steps"): 0,
    ("trajectory", "score_fit_lr"): 0.01,
    ("trajectory", "score_fit_margin"): 0.5,
    ("trajectory", "score_fit_views"): "start",
    ("w_mode",): 1.0,
}


RENAMED_SECTIONS = {"data": "world"}  # older name -> name; a checkpoint may predate the rename


def params_from_checkpoint(raw: dict[str, Any]) -> Params:
    """``params_from_dict`` of a checkpoint's params, its sections under their current names
    (``RENAMED_SECTIONS``) and the ``ADDED_SETTINGS`` it predates filled in; anything else
    missing or unknown is refused as in params.yaml."""
    require(isinstance(raw, dict), "params must be a mapping at the top level")
    filled = json.loads(json.dumps(raw))  # a deep copy
    for old, new in RENAMED_SECTIONS.items():
        if old in filled and new not in filled:
            filled[new] = filled.pop(old)
    for path, value in ADDED_SETTINGS.items():
        section = filled
        for key in path[:-1]:
            section = section.get(key) if isinstance(section, dict) else None
        if isinstance(section, dict):
            section.setdefault(path[-1], value)
    return params_from_dict(filled)


class _ParamsLoader(yaml.SafeLoader):
    """PyYAML's safe loader, made strict: a duplicate key is an error, and ``1e-4`` is
    a number, as in YAML 1.2 and in DVC (YAML 1.1 wants ``1.0e-4`` and reads ``1e-4``
    as a string)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen = set()
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


_ParamsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"),
)


def _read_yaml(path: Path) -> Any:
    """The parsed file; ``ConfigError`` on one line, with the line and column, if it is not valid YAML."""
    try:
        text = read_text(path, "params file", MAX_PARAMS_BYTES)
    except UserError as exc:
        raise ConfigError(str(exc)) from None
    try:
        return yaml.load(text, Loader=_ParamsLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(f"{path} is not valid YAML: {exc.problem}{where}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ConfigError(f"{path} is nested too deeply to be a params file") from None


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate params.yaml; raise ``ConfigError`` naming any bad key."""
    path = Path(path)
    raw = _read_yaml(path)
    require(raw is not None, f"{path} is empty")
    return params_from_dict(raw)


def to_dict(obj: Any) -> Any:
    """A plain nested dict of a config object, for logging and ``info.json``."""
    return dataclasses.asdict(obj)
