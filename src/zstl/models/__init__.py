"""Encoders and the two models: embedding mode (contrastive) and trajectory mode (decoder).

- ``encoders`` (depth, LiDAR, action) and ``text`` (the sentence encoder and its adapter);
- ``embedding`` and ``trajectory``: the two models, built by ``build_*_model(params)``;
- ``checkpoint``: saving and loading either model, hashed and checked;
- ``param_counts``: parameter counts per component (``zstl info``).

May import ``zstl.core``, ``zstl.schema``, ``zstl.config`` and ``zstl.sim``.
"""

from zstl.models.embedding import EmbeddingModel, build_embedding_model
from zstl.models.text import TINY_RANDOM_BERT, TextEncoder, TextModelNotFound, tiny_text_backbone
from zstl.models.trajectory import TrajectoryModel, build_trajectory_model, load_encoders_from_embedding

__all__ = [
    "EmbeddingModel",
    "TINY_RANDOM_BERT",
    "TextEncoder",
    "TextModelNotFound",
    "TrajectoryModel",
    "build_embedding_model",
    "build_trajectory_model",
    "load_encoders_from_embedding",
    "tiny_text_backbone",
]
