"""``zstl info`` parameter counts."""

from __future__ import annotations

import pytest

from zstl.config import LidarConfig, Params, TextConfig, TrajectoryConfig
from zstl.models.param_counts import format_info, model_counts, parameter_counts
from zstl.models.embedding import build_embedding_model
from zstl.models.trajectory import build_trajectory_model

# the paper's trajectory model: one [CLS] text token, no FiLM, a trainable ResNet-18, no stop head
PAPER_MODEL = TrajectoryConfig(text_pathway="cls", text_tokens=1, film=False, freeze_vision=False, stop_head=False, modes=1)
TINY = Params(text=TextConfig(model="tiny-random-bert"), lidar=LidarConfig(channels=8), trajectory=PAPER_MODEL)


@pytest.fixture(scope="module")
def bert_counts() -> dict:
    return model_counts(TINY, "bert-base-uncased")


def test_meta_counts_equal_counts_of_real_models():
    counts = model_counts(TINY, "tiny-random-bert")
    assert counts["embedding"] == parameter_counts(build_embedding_model(TINY))
    assert counts["trajectory"] == parameter_counts(build_trajectory_model(TINY))


def test_components_add_up_and_frozen_text_is_not_trainable():
    counts = model_counts(TINY, "tiny-random-bert")["trajectory"]
    parts = [v for k, v in counts.items() if k != "all"]
    assert counts["all"] == (sum(t for t, _ in parts), sum(g for _, g in parts))
    assert set(counts) == {"all", "text", "depth", "lidar", "action", "proj", "context", "decoder", "numerals"}
    assert counts["text"][1] == 2 * 32  # only the LayerNorm after the frozen backbone


def test_bert_base_sizes_are_those_of_the_paper(bert_counts):
    # the paper: about 121M (embedding) and 125M (trajectory) parameters
    assert 118e6 < bert_counts["embedding"]["all"][0] < 124e6
    assert 121e6 < bert_counts["trajectory"]["all"][0] < 127e6
    assert bert_counts["trajectory"]["text"][0] == 108_893_184  # BertModel without its unused pooler


def test_format_info_reports_both_text_models(bert_counts):
    text = format_info(TINY)
    assert "tiny-random-bert" in text and "bert-base-uncased" in text
    assert f"{bert_counts['trajectory']['all'][0]:,}" in text
    assert f"{model_counts(TINY, 'tiny-random-bert')['embedding']['all'][0]:,}" in text
