"""Numerals: the quantities of an instruction, read from its text and embedded as tokens.

An instruction such as "go forward 1.7 m, then turn left thirty degrees" carries numbers
that a subword text encoder sees only as pieces of strings. ``read_numerals`` takes them
out as values: digits and decimals ("2", "1.7", ".5"), number words ("forty-five",
"one hundred and twenty", "two point two five"), halves ("half a meter", "a meter and a
half") and "a"/"an" before a unit word ("a metre"), each with its unit: a length in
metres, an angle in degrees, or none.

The reader only reads numbers and their units. It knows no directions, categories or
tasks: "turn left", "a quarter turn", "half a circle" and "turn around" hold no numeral
for it, and what they mean is left to the model.

It is a tokeniser (one linear regular-expression scan) and a left-to-right parser of
small grammar rules, each looking a bounded number of tokens ahead, except a "point"
decimal, which consumes its digits; every token is therefore read a bounded number of
times and the work is linear in the length of the text.

``NumeralTokens`` follows xVal (Golkar et al. 2023, "xVal: A Continuous Number Encoding
for Large Language Models"): a number is a learned direction scaled by its value, so the
embedding is a continuous function of the value. Here the direction depends on the
unit, unit and slot embeddings are added, and an MLP and a LayerNorm follow. Values are
first scaled per unit and clamped to [-5, 5], the range xVal normalises numbers into.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor, nn

from zstl.models.dropout import Dropout

UNITS = ("none", "length", "angle")
MAX_NUMERALS = 2
VALUE_LIMIT = 5.0
# A feature is the value divided by its unit's typical size: metres, right angles, and
# unitless counts of up to a few tens.
FEATURE_SCALE = {"none": 30.0, "length": 1.0, "angle": 90.0}

# Words of a number. Ordinals ("first", "second") and "once" are not numbers.
ONES = {"zero": 0, "one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8, "nine": 9}
TEENS = {
    "ten": 10, "eleven": 11, "twelve": 12, "thirteen": 13, "fourteen": 14,
    "fifteen": 15, "sixteen": 16, "seventeen": 17, "eighteen": 18, "nineteen": 19,
}  # fmt: skip
TENS = {"twenty": 20, "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70, "eighty": 80, "ninety": 90}
ARTICLES = ("a", "an")

# Unit words: (unit, how many of them make one metre or one degree).
_LENGTH_WORDS = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
    "cm": 100.0, "centimeter": 100.0, "centimeters": 100.0, "centimetre": 100.0, "centimetres": 100.0,
    "mm": 1000.0, "millimeter": 1000.0, "millimeters": 1000.0, "millimetre": 1000.0, "millimetres": 1000.0,
}  # fmt: skip
_ANGLE_WORDS = {"deg": 1.0, "degs": 1.0, "degree": 1.0, "degrees": 1.0, "°": 1.0, "º": 1.0}
UNIT_WORDS: dict[str, tuple[str, float]] = {
    **{word: ("length", per) for word, per in _LENGTH_WORDS.items()},
    **{word: ("angle", per) for word, per in _ANGLE_WORDS.items()},
}
# "a meter" is one metre; "a m" and "a deg" are not read (as in "a.m.").
SPELLED_UNITS = frozenset(word for word in UNIT_WORDS if len(word) > 3)

# Decimals (".5", "1.7"), integers, words, the degree signs and single punctuation marks.
# Hyphens and whitespace separate tokens without being one, so "forty-five" is two words
# and "1.5m" is a number and a unit.
_TOKEN = re.compile(r"[0-9]*\.[0-9]+|[0-9]+|[a-z]+|[°º]|[^\w\s-]")
_DIGITS = re.compile(r"[0-9]*\.?[0-9]+")


@dataclass(frozen=True)
class Numeral:
    """A quantity read from text: a length in metres, an angle in degrees, or a bare number."""

    value: float
    unit: str

    def __post_init__(self) -> None:
        if self.unit not in UNITS:
            raise ValueError(f"numeral unit must be one of {UNITS}, got {self.unit!r}")


def tokenize(text: str) -> list[str]:
    """The lower-cased tokens of ``text``: numbers, words, degree signs, punctuation."""
    return _TOKEN.findall(text.lower())


def _at(tokens: Sequence[str], i: int) -> str:
    return tokens[i] if i < len(tokens) else ""


def _below_hundred(tokens: Sequence[str], i: int) -> tuple[int, int] | None:
    """0..99 in words at ``i``: "seven", "fifteen", "forty", "forty five"; (value, next index)."""
    word = _at(tokens, i)
    if word in TENS:
        ones = ONES.get(_at(tokens, i + 1), 0)
        return (TENS[word] + ones, i + 2) if ones else (TENS[word], i + 1)
    if word in TEENS:
        return TEENS[word], i + 1
    if word in ONES:
        return ONES[word], i + 1
    return None


def _integer_words(tokens: Sequence[str], i: int) -> tuple[int, int] | None:
    """An integer in words at ``i``, up to "nine hundred [and] ninety nine"; (value, next index)."""
    word = _at(tokens, i)
    if _at(tokens, i + 1) != "hundred" or not (word in ARTICLES or ONES.get(word, 0) >= 1):
        return _below_hundred(tokens, i)
    hundreds = 100 * ONES.get(word, 1)
    after_and = _below_hundred(tokens, i + 3) if _at(tokens, i + 2) == "and" else None
    rest = after_and or _below_hundred(tokens, i + 2)
    return (hundreds + rest[0], rest[1]) if rest else (hundreds, i + 2)


def _decimal_digits(tokens: Sequence[str], i: int) -> tuple[str, int] | None:
    """ "point" and digit words at ``i`` ("point two five"): ("25", next index), or None."""
    if _at(tokens, i) != "point":
        return None
    j = i + 1
    while _at(tokens, j) in ONES:
        j += 1
    return ("".join(str(ONES[word]) for word in tokens[i + 1 : j]), j) if j > i + 1 else None


def _number(tokens: Sequence[str], i: int) -> tuple[float, int] | None:
    """A number at ``i``, in digits or in words; (value, next index), or None."""
    if _DIGITS.fullmatch(_at(tokens, i)):
        return float(tokens[i]), i + 1
    integer = _integer_words(tokens, i)
    whole, j = integer if integer else (0, i)
    decimals = _decimal_digits(tokens, j)
    if decimals:
        return float(f"{whole}.{decimals[0]}"), decimals[1]
    return (float(whole), j) if integer else None


def _and_a_half(tokens: Sequence[str], i: int) -> bool:
    return tokens[i : i + 3] == ["and", "a", "half"]


def _count(tokens: Sequence[str], i: int) -> tuple[float, int, bool] | None:
    """How many units a quantity at ``i`` counts: (count, index after it, whether it has a half).

    A number, perhaps followed by "and a half"; or "half", "half a"/"an", "a"/"an" directly
    before a unit word, which then must follow.
    """
    number = _number(tokens, i)
    if number:
        value, j = number
        return (value + 0.5, j + 3, True) if _and_a_half(tokens, j) else (value, j, False)
    word = _at(tokens, i)
    if word == "half":
        j = i + 2 if _at(tokens, i + 1) in ARTICLES else i + 1
        return (0.5, j, True) if _at(tokens, j) in UNIT_WORDS else None
    if word in ARTICLES and _at(tokens, i + 1) in SPELLED_UNITS:
        return 1.0, i + 1, False
    return None


def _quantity(tokens: Sequence[str], i: int) -> tuple[Numeral, int] | None:
    """The quantity that starts at ``i`` and the index after it, or None."""
    count = _count(tokens, i)
    if count is None:
        return None
    value, j, has_half = count
    if _at(tokens, j) not in UNIT_WORDS:
        return Numeral(value, "none"), j
    unit, per = UNIT_WORDS[tokens[j]]
    j += 1
    if not has_half and _and_a_half(tokens, j):  # "a meter and a half"
        value, j = value + 0.5, j + 3
    return Numeral(value / per, unit), j


def read_numerals(text: str) -> tuple[Numeral, ...]:
    """Every quantity of ``text``, in order of appearance; lengths in metres, angles in degrees.

    >>> read_numerals("drive a meter and a half, then turn right 45°")
    (Numeral(value=1.5, unit='length'), Numeral(value=45.0, unit='angle'))
    """
    tokens = tokenize(text)
    found: list[Numeral] = []
    i = 0
    while i < len(tokens):
        quantity = _quantity(tokens, i)
        if quantity is None:
            i += 1
        else:
            numeral, i = quantity
            found.append(numeral)
    return tuple(found)


def scaled_value(numeral: Numeral) -> float:
    """The numeral's feature: its value over its unit's ``FEATURE_SCALE``, clamped to [-5, 5]."""
    return min(max(numeral.value / FEATURE_SCALE[numeral.unit], -VALUE_LIMIT), VALUE_LIMIT)


def numeral_features(texts: Sequence[str], max_numerals: int = MAX_NUMERALS) -> tuple[Tensor, Tensor]:
    """The first ``max_numerals`` quantities of each text, as (units, values).

    units: (B, N) long, 0 for an empty slot, else 1 + ``UNITS.index(unit)``.
    values: (B, N) float32, ``scaled_value`` of each quantity, 0 in an empty slot.
    """
    if max_numerals < 0:
        raise ValueError(f"max_numerals must be >= 0, got {max_numerals}")
    units = torch.zeros(len(texts), max_numerals, dtype=torch.long)
    values = torch.zeros(len(texts), max_numerals, dtype=torch.float32)
    for row, text in enumerate(texts):
        for slot, numeral in enumerate(read_numerals(text)[:max_numerals]):
            units[row, slot] = 1 + UNITS.index(numeral.unit)
            values[row, slot] = scaled_value(numeral)
    return units, values


class NumeralTokens(nn.Module):
    """forward(units (B, N), values (B, N)) -> (B, N, dim): one token per numeral slot.

    Token k is LayerNorm(MLP(slot[k] + unit[u] + value * direction[u])) for the slot's unit
    index u (0: empty, whose token is a learned constant per slot).
    """

    def __init__(self, dim: int, max_numerals: int = MAX_NUMERALS, dropout: float = 0.0) -> None:
        super().__init__()
        if dim < 1 or max_numerals < 1:
            raise ValueError(f"dim and max_numerals must be >= 1, got {dim} and {max_numerals}")
        self.max_numerals = max_numerals
        self.slot_embedding = nn.Embedding(max_numerals, dim)
        self.unit_embedding = nn.Embedding(1 + len(UNITS), dim)
        self.value_direction = nn.Embedding(1 + len(UNITS), dim)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), Dropout(dropout), nn.Linear(dim, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, units: Tensor, values: Tensor) -> Tensor:
        slots = units.shape[-1]
        if slots > self.max_numerals:
            raise ValueError(f"got {slots} numeral slots, the module has {self.max_numerals}")
        values = values.to(self.value_direction.weight.dtype)
        x = self.slot_embedding.weight[:slots] + self.unit_embedding(units)  # (N, D) + (B, N, D)
        x = x + values[..., None] * self.value_direction(units)  # (B, N, 1) * (B, N, D)
        return self.norm(self.mlp(x))  # (B, N, D)

    def encode(self, texts: Sequence[str]) -> Tensor:
        """The tokens of each text's first ``max_numerals`` quantities: (B, N, dim)."""
        units, values = numeral_features(texts, self.max_numerals)
        device = self.slot_embedding.weight.device
        return self(units.to(device), values.to(device))
