"""Encoders and the two models: embedding mode (contrastive) and trajectory mode (decoder)."""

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
