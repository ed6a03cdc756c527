"""Numeral reader and numeral tokens: what is read, what is not, features, gradients."""

from __future__ import annotations

import pytest
import torch

from zstl.models.numerals import MAX_NUMERALS, UNITS, Numeral, NumeralTokens, numeral_features, read_numerals


def _m(value: float) -> Numeral:
    return Numeral(value, "length")


def _deg(value: float) -> Numeral:
    return Numeral(value, "angle")


def _n(value: float) -> Numeral:
    return Numeral(value, "none")


def _assert_reads(text: str, expected: tuple[Numeral, ...]) -> None:
    got = read_numerals(text)
    assert [n.unit for n in got] == [n.unit for n in expected], text
    assert [n.value for n in got] == pytest.approx([n.value for n in expected]), text


@pytest.mark.parametrize(
    "text, expected",
    [
        ("go forward 2", (_n(2),)),
        ("go forward 1.7 m", (_m(1.7),)),
        ("move 0.3 meters", (_m(0.3),)),
        ("move .5 metres", (_m(0.5),)),
        ("drive 2.0 meter.", (_m(2.0),)),
        ("Turn 45 DEGREES", (_deg(45),)),
    ],
)
def test_digits_and_decimals(text, expected):
    _assert_reads(text, expected)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("go zero meters", (_m(0),)),
        ("go seven metres", (_m(7),)),
        ("back up nineteen centimeters", (_m(0.19),)),
        ("turn left thirty degrees", (_deg(30),)),
        ("turn thirty five degrees", (_deg(35),)),
        ("turn forty-five degrees", (_deg(45),)),
        ("turn ninety-nine deg", (_deg(99),)),
        ("turn one hundred and thirty five degrees", (_deg(135),)),
        ("turn a hundred and twenty degrees", (_deg(120),)),
        ("turn one hundred twenty degrees", (_deg(120),)),
        ("turn two hundred degrees", (_deg(200),)),
        ("go one point five meters", (_m(1.5),)),
        ("go zero point seven meters", (_m(0.7),)),
        ("go point five meters", (_m(0.5),)),
        ("go two point two five meters", (_m(2.25),)),
    ],
)
def test_number_words(text, expected):
    _assert_reads(text, expected)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("go half a meter", (_m(0.5),)),
        ("go half a metre forward", (_m(0.5),)),
        ("go a meter and a half", (_m(1.5),)),
        ("go one and a half meters", (_m(1.5),)),
        ("go two and a half metres", (_m(2.5),)),
        ("go 1 and a half m", (_m(1.5),)),
        ("go a meter", (_m(1.0),)),
        ("go a metre", (_m(1.0),)),
        ("go one meter", (_m(1.0),)),
        ("turn a degree", (_deg(1.0),)),
        ("one and a half", (_n(1.5),)),
    ],
)
def test_halves_and_a_unit_after_an_article(text, expected):
    _assert_reads(text, expected)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("back up 70 cm", (_m(0.7),)),
        ("back up 30cm", (_m(0.3),)),
        ("back up seventy centimetres", (_m(0.7),)),
        ("back up 250 mm", (_m(0.25),)),
        ("go 1.5m", (_m(1.5),)),
        ("turn 90°", (_deg(90),)),
        ("turn 90 °", (_deg(90),)),
        ("turn 90deg", (_deg(90),)),
        ("turn ninety degrees.", (_deg(90),)),
    ],
)
def test_units_are_converted_and_may_be_attached(text, expected):
    _assert_reads(text, expected)


@pytest.mark.parametrize(
    "text",
    [
        "make a quarter turn",
        "turn around",
        "take the next left",
        "take a left",
        "go forward a bit",
        "turn half a circle",
        "take the second left, first door, once",
        "wait until a.m. and take a m",
        "",
        "...,,;;--",
    ],
)
def test_directions_and_categories_are_not_read(text):
    assert read_numerals(text) == ()


@pytest.mark.parametrize(
    "text, expected",
    [
        ("go 2 m and turn 90 degrees", (_m(2), _deg(90))),
        ("drive a meter and a half, then turn right", (_m(1.5),)),
        ("move 1 meter and then 2 meters", (_m(1), _m(2))),
        ("Turn 45°, then go 2 m.", (_deg(45), _m(2))),
        ("turn 30 degrees, go 3, then 40 cm", (_deg(30), _n(3), _m(0.4))),
        ("go one two three", (_n(1), _n(2), _n(3))),
    ],
)
def test_several_quantities_in_order(text, expected):
    _assert_reads(text, expected)


def test_a_long_text_is_read_whole():
    text = "go 1 and a half m, turn point five degrees and " * 5000
    numerals = read_numerals(text)
    assert len(numerals) == 10000
    assert set(numerals) == {_m(1.5), _deg(0.5)}


def test_numeral_rejects_an_unknown_unit():
    with pytest.raises(ValueError, match="unit"):
        Numeral(1.0, "seconds")


def test_features_shapes_units_and_empty_slots():
    units, values = numeral_features(["turn left", "go 2 m", "turn 90 degrees and go 3 times"])
    assert units.shape == values.shape == (3, MAX_NUMERALS)
    assert units.dtype == torch.long and values.dtype == torch.float32
    length, angle, none = (1 + UNITS.index(u) for u in ("length", "angle", "none"))
    assert units.tolist() == [[0, 0], [length, 0], [angle, none]]
    assert values[0].tolist() == [0.0, 0.0] and values[1, 1].item() == 0.0


def test_features_are_scaled_per_unit_and_clamped():
    _, values = numeral_features(["go 1.5 m", "turn 45 degrees", "go 3", "go 12 m", "turn 900 degrees", "go 1000"])
    assert values[:, 0].tolist() == pytest.approx([1.5, 0.5, 0.1, 5.0, 5.0, 5.0])


def test_features_keep_only_the_first_numerals():
    units, values = numeral_features(["go 1 m, 2 m, 3 m and 4 m"], max_numerals=3)
    assert units.shape == (1, 3)
    assert values[0].tolist() == pytest.approx([1.0, 2.0, 3.0])
    empty_units, empty_values = numeral_features([], max_numerals=3)
    assert empty_units.shape == empty_values.shape == (0, 3)


def test_tokens_shape_and_encode_match_forward():
    torch.manual_seed(0)
    module = NumeralTokens(16).eval()
    texts = ["go 2 m then turn 90 degrees", "turn left", "go 1 m"]
    tokens = module(*numeral_features(texts))
    assert tokens.shape == (3, MAX_NUMERALS, 16)
    assert torch.equal(module.encode(texts), tokens)
    with pytest.raises(ValueError, match="slots"):
        module(torch.zeros(1, MAX_NUMERALS + 1, dtype=torch.long), torch.zeros(1, MAX_NUMERALS + 1))


def test_gradients_reach_the_value_direction_and_unit_embedding():
    torch.manual_seed(0)
    module = NumeralTokens(8)
    units, values = numeral_features(["go 2 m then turn 90 degrees", "go 3"])
    (module(units, values) * torch.randn(2, MAX_NUMERALS, 8)).sum().backward()
    used = units.unique()  # the empty slot's 0 and the three units
    assert used.tolist() == [0, 1, 2, 3]
    assert module.unit_embedding.weight.grad[used].abs().sum(dim=1).gt(0).all()
    assert module.value_direction.weight.grad[used[1:]].abs().sum(dim=1).gt(0).all()
    assert module.value_direction.weight.grad[0].abs().sum() == 0  # an empty slot carries no value


def test_tokens_pass_gradcheck_in_float64():
    torch.manual_seed(0)
    module = NumeralTokens(4).double()
    units = torch.tensor([[2, 3], [1, 0]])
    values = torch.tensor([[0.7, -0.4], [1.3, 0.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: module(units, v), (values,))


def test_a_small_change_of_value_changes_the_token_a_little():
    torch.manual_seed(0)
    module = NumeralTokens(16).eval()
    units = torch.full((3, 1), 1 + UNITS.index("length"))
    values = torch.tensor([[1.0], [1.0 + 1e-4], [2.0]])
    tokens = module(units, values)
    small = (tokens[1] - tokens[0]).norm().item()
    large = (tokens[2] - tokens[0]).norm().item()
    assert 0 < small < 1e-2
    assert large > 100 * small


def test_same_value_in_another_unit_gives_another_token():
    torch.manual_seed(0)
    module = NumeralTokens(16).eval()
    units = torch.tensor([[1 + UNITS.index("length")], [1 + UNITS.index("angle")]])
    tokens = module(units, torch.ones(2, 1))
    assert not torch.allclose(tokens[0], tokens[1])


def test_seeded_modules_and_dropout_are_deterministic():
    def run() -> torch.Tensor:
        torch.manual_seed(7)
        module = NumeralTokens(16, dropout=0.5).train()
        return module.encode(["go 1.5 m and turn 30 degrees", "back up 70 cm"])

    first = run()
    assert torch.equal(first, run())
    torch.manual_seed(8)
    assert not torch.equal(first, NumeralTokens(16).encode(["go 1.5 m and turn 30 degrees", "back up 70 cm"]))
