import numpy as np

from zstl.sim.instructions import CATEGORIES, MAX_WORDS, TEMPLATES, phrasings, render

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
            for _ in range(20):
                text = render(category, TASKS.get(category, {}), k, rng)
                assert 1 <= len(text.split()) <= MAX_WORDS
                assert "{" not in text


def test_held_out_phrasings_are_disjoint():
    for category in CATEGORIES:
        main, zs = phrasings(category, 2, False), phrasings(category, 2, True)
        assert len(zs) == 2 and not set(main) & set(zs) and len(main) >= 4


def test_numbers_as_digits_and_words():
    rng = np.random.default_rng(1)
    texts = {render("forward", {"distance": 2.0}, 0, rng) for _ in range(60)}
    assert any("2 m" in t for t in texts) and any("two meters" in t for t in texts)
