import numpy as np
import pytest

from zstl.sim.instructions import CATEGORIES, GROUPS, MAX_WORDS, TEMPLATES, angle_phrase, decimal_words
from zstl.sim.instructions import distance_phrase, integer_words, phrasings, render
from zstl.sim.tasks import FORWARD_DISTANCES, TURN_ANGLES

TASKS = {
    "forward": {"distance": 2.5},
    "backward": {"distance": 1.0},
    "turn_left": {"angle": 135},
    "turn_right": {"angle": 45},
    "forward_then_turn": {"distance": 0.5, "side": "left"},
    "approach": {"target": "wall"},
    "take_opening": {"side": "right"},
}


def test_every_template_renders_within_the_word_limit():
    rng = np.random.default_rng(0)
    for category in CATEGORIES:
        for k in range(len(TEMPLATES[category])):
            for _ in range(5):
                text = render(category, TASKS.get(category, {}), k, rng)
                assert 1 <= len(text.split()) <= MAX_WORDS
                assert "{" not in text and "<" not in text and "  " not in text


def test_the_phrasing_groups_partition_the_templates():
    for category in CATEGORIES:
        groups = {g: phrasings(category, g) for g in GROUPS}
        ids = [i for g in GROUPS for i in groups[g]]
        assert sorted(ids) == list(range(len(TEMPLATES[category])))
        assert len(groups["zs_val"]) >= 2 and len(groups["zs_instructions"]) >= 2 and len(groups["train"]) >= 10
        texts = {g: {TEMPLATES[category][i] for i in groups[g]} for g in GROUPS}
        assert not texts["train"] & texts["zs_val"] and not texts["train"] & texts["zs_instructions"]
        assert not texts["zs_val"] & texts["zs_instructions"]


def test_zs_val_and_zs_instructions_render_disjoint_instructions():
    rng = np.random.default_rng(3)
    rendered = {g: set() for g in GROUPS}
    for category in CATEGORIES:
        for g in GROUPS:
            for k in phrasings(category, g):
                rendered[g] |= {render(category, TASKS.get(category, {}), k, rng) for _ in range(5)}
    assert not rendered["zs_val"] & rendered["zs_instructions"]
    assert not rendered["train"] & (rendered["zs_val"] | rendered["zs_instructions"])


def test_an_unknown_group_is_refused():
    with pytest.raises(ValueError, match="group"):
        phrasings("forward", "zs_layouts")


def test_number_words():
    assert integer_words(35) == "thirty five" and integer_words(90) == "ninety" and integer_words(12) == "twelve"
    assert integer_words(135) in ("one hundred and thirty five", "one hundred thirty five")
    assert decimal_words(1.5) == "one point five" and decimal_words(0.3) == "zero point three" and decimal_words(2.0) == "two"


def test_distances_in_every_number_style():
    rng = np.random.default_rng(1)
    texts = {distance_phrase(1.5, rng) for _ in range(300)}
    for expected in ("1.5 m", "1.5 meters", "1.5 metres", "one point five meters", "one and a half metres", "a meter and a half"):
        assert expected in texts
    small = {distance_phrase(0.7, rng) for _ in range(300)}
    assert {"70 cm", "seventy centimeters", "0.7 m"} <= small
    assert {"1 meter", "a metre", "one meter"} <= {distance_phrase(1.0, rng) for _ in range(300)}


def test_every_grid_value_renders_as_digits_and_words():
    rng = np.random.default_rng(2)
    for d in FORWARD_DISTANCES:
        texts = {distance_phrase(d, rng) for _ in range(200)}
        assert any(t[0].isdigit() for t in texts) and any(t[0].isalpha() for t in texts)
    for a in TURN_ANGLES:
        texts = {angle_phrase(a, rng) for _ in range(100)}
        assert {f"{a} degrees", f"{a}°", f"{a} deg"} <= texts and any(t.startswith(integer_words(a)[:3]) for t in texts)
