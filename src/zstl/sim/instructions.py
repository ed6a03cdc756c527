"""Natural-language instructions for the eleven categories, from a small grammar.

Every category has three disjoint groups of phrasings:

* ``train``: the grammar of train, val and test (verbs x directions x word orders), the
  only phrasings a model is trained or selected on;
* ``zs_val``: held-out phrasings with their own words, for choosing language changes;
* ``zs_instructions``: held-out phrasings for reporting, never used to choose anything.

Distances and angles are written in many number styles: digits and decimals ("1.7 m",
"0.3 metres"), number words ("one point five meters", "thirty degrees"), halves ("a meter
and a half") and centimetres; optional prefixes and suffixes add variety.
"""

from __future__ import annotations

import itertools

import numpy as np

CATEGORIES = (
    "forward",
    "backward",
    "turn_left",
    "turn_right",
    "turn_around",
    "stop",
    "forward_then_turn",
    "approach",
    "follow_corridor",
    "take_opening",
    "go_around",
)

# Categories whose target depends on what the robot perceives, not only on the text.
PERCEPTION_CATEGORIES = ("approach", "follow_corridor", "take_opening", "go_around")

GROUPS = ("train", "zs_val", "zs_instructions")


def _expand(patterns: tuple[str, ...], **words: tuple[str, ...]) -> tuple[str, ...]:
    """Every pattern with every combination of the named word lists (``<name>`` slots)."""
    out: list[str] = []
    for pattern in patterns:
        names = [n for n in words if f"<{n}>" in pattern]
        for choice in itertools.product(*(words[n] for n in names)):
            text = pattern
            for name, word in zip(names, choice):
                text = text.replace(f"<{name}>", word)
            out.append(" ".join(text.split()))
    return tuple(dict.fromkeys(out))


def _turn_grammar(side: str, sense: str) -> tuple[str, ...]:
    return _expand(
        (
            "<verb> <side> {a}",
            "<verb> <side> by {a}",
            "<verb> {a} to the <side>",
            "<verb> to the <side> {a}",
            "<verb> {a} <sense>",
            "make a {a} turn to the <side>",
        ),
        verb=("turn", "rotate", "spin", "swing", "twist"),
        side=(side,),
        sense=(sense,),
    )


_TRAIN: dict[str, tuple[str, ...]] = {
    "forward": _expand(
        ("<verb> <dir> {d}", "<verb> {d} <dir>", "<verb> <dir> for {d}", "advance {d}", "push forward {d}"),
        verb=("move", "go", "drive", "head", "travel", "ride"),
        dir=("forward", "forwards", "ahead", "straight", "straight ahead"),
    ),
    "backward": _expand(
        ("<verb> <dir> {d}", "<verb> {d} <dir>", "back up {d}", "back up by {d}", "reverse {d}", "reverse by {d}"),
        verb=("move", "go", "drive", "travel", "head"),
        dir=("backward", "backwards", "back", "in reverse"),
    ),
    "turn_left": _turn_grammar("left", "counterclockwise"),
    "turn_right": _turn_grammar("right", "clockwise"),
    "turn_around": (
        "turn around",
        "turn round",
        "do a u-turn in place",
        "make a u-turn",
        "face the other way",
        "face the opposite direction",
        "spin around",
        "turn to face backwards",
        "rotate half a circle",
        "do a half turn",
    ),
    "stop": (
        "stop",
        "halt",
        "stay where you are",
        "do not move",
        "don't move",
        "hold your position",
        "stay put",
        "hold still",
        "wait",
        "stop moving",
    ),
    "forward_then_turn": _expand(
        ("<go> {d} <then> {side}", "<go> {d} and <turn> {side}"),
        go=("go forward", "move ahead", "drive forward", "advance", "travel straight", "go straight"),
        then=("then turn", "and then turn", "then go", "before turning", "then turn to the"),
        turn=("turn", "go"),
    ),
    "approach": _expand(
        ("<verb> the {target} <where>", "<verb> the {target} <where> and <stop>", "approach the {target} <where>"),
        verb=("drive up to", "go to", "move toward", "get close to", "head toward", "go up to"),
        where=("", "ahead", "in front", "in front of you"),
        stop=("stop", "halt"),
    ),
    "follow_corridor": _expand(
        ("<verb> the <way>", "keep <verbing> the <way>"),
        verb=("follow", "go down", "drive along", "continue through", "go along", "drive down"),
        verbing=("following", "going down", "driving along"),
        way=("corridor", "hallway", "hall"),
    ),
    "take_opening": _expand(
        (
            "take the next {side}",
            "take the next {side} turn",
            "turn into the next <opening> on the {side}",
            "go into the next {side} <opening>",
            "take the next <opening> on the {side}",
            "turn {side} at the next <opening>",
            "enter the next passage on your {side}",
        ),
        opening=("opening", "doorway", "side corridor"),
    ),
    "go_around": _expand(
        ("<verb> the <thing> <where>", "avoid the <thing> <where>"),
        verb=("go around", "steer around", "pass", "get past", "drive past", "go past"),
        thing=("obstacle", "object", "thing"),
        where=("", "ahead", "in front", "in front of you"),
    ),
}

# Held out for choosing language changes: words and orders the training grammar never uses.
_ZS_VAL: dict[str, tuple[str, ...]] = {
    "forward": ("scoot forward {d}", "make your way forward {d}", "cover {d} going forward"),
    "backward": ("step back {d}", "withdraw {d}", "pull back {d}"),
    "turn_left": ("swivel left {a}", "bear left {a}", "veer {a} toward your left"),
    "turn_right": ("swivel right {a}", "bear right {a}", "veer {a} toward your right"),
    "turn_around": ("flip around in place", "switch to the opposite heading", "turn yourself around"),
    "stop": ("cease moving", "stay stationary", "stand still"),
    "forward_then_turn": ("cover {d} then swing {side}", "go {d} ahead, then make a {side}", "push on {d} and bear {side}"),
    "approach": ("make your way to the {target} and wait", "pull up at the {target}", "come up to the {target}"),
    "follow_corridor": ("travel the length of the hall", "carry on down the corridor", "keep to the corridor"),
    "take_opening": ("turn off at the next {side}", "head into the next gap on the {side}", "branch off {side} at the next gap"),
    "go_around": ("maneuver around the blocker ahead", "skirt the obstacle in front", "weave past the object ahead"),
}

# Held out for reporting only (``zs_instructions``).
_ZS_INSTRUCTIONS: dict[str, tuple[str, ...]] = {
    "forward": ("roll forward {d}", "proceed {d} straight ahead"),
    "backward": ("retreat {d}", "roll back {d}"),
    "turn_left": ("pivot left by {a}", "yaw left {a}"),
    "turn_right": ("pivot right by {a}", "yaw right {a}"),
    "turn_around": ("about face", "reverse your heading"),
    "stop": ("freeze", "remain still"),
    "forward_then_turn": ("after {d} forward turn {side}", "head {d} forward and then face {side}"),
    "approach": ("advance until the {target}", "close in on the {target} ahead"),
    "follow_corridor": ("stay in the hallway and keep going", "navigate along the passage"),
    "take_opening": ("use the next {side} exit", "pick the next opening to the {side}"),
    "go_around": ("drive around the object ahead", "bypass the obstacle in your path"),
}

# Every phrasing of a category, indexed by its template id: the groups in ``GROUPS`` order.
TEMPLATES: dict[str, tuple[str, ...]] = {c: _TRAIN[c] + _ZS_VAL[c] + _ZS_INSTRUCTIONS[c] for c in CATEGORIES}
_GROUP_TEMPLATES = {"train": _TRAIN, "zs_val": _ZS_VAL, "zs_instructions": _ZS_INSTRUCTIONS}

PREFIXES = ("", "", "", "", "please ", "now ", "robot, ", "okay ", "alright, ", "hey robot, ", "could you ")
SUFFIXES = ("", "", "", "", " please", " now", " carefully", " immediately", " right away", " when ready")

MAX_WORDS = 14

_ONES = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven",
         "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen", "nineteen")
_TENS = ("", "", "twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety")


def integer_words(n: int, rng: np.random.Generator | None = None) -> str:
    """``n`` (0 <= n < 1000) in words: "thirty five", "one hundred and twenty" or "a hundred twenty"."""
    if n < 20:
        return _ONES[n]
    if n < 100:
        return _TENS[n // 10] + ("" if n % 10 == 0 else " " + _ONES[n % 10])
    hundreds, rest = divmod(n, 100)
    head = "a hundred" if hundreds == 1 and rng is not None and rng.random() < 0.3 else f"{_ONES[hundreds]} hundred"
    if rest == 0:
        return head
    joiner = " and " if rng is None or rng.random() < 0.5 else " "
    return head + joiner + integer_words(rest, rng)


def decimal_words(x: float) -> str:
    """A value with one decimal in words: "one point five", "zero point three", "two"."""
    tenths = int(round(x * 10))
    whole, frac = divmod(tenths, 10)
    return integer_words(whole) + ("" if frac == 0 else f" point {_ONES[frac]}")


def _pick(options: list[str], rng: np.random.Generator) -> str:
    return options[int(rng.integers(len(options)))]


def distance_phrase(d: float, rng: np.random.Generator) -> str:
    """A distance in one of the number styles: "1.7 m", "2 metres", "one point five meters",
    "a meter and a half", "half a meter", "70 cm", ..."""
    tenths = int(round(d * 10))
    whole, half = tenths // 10, tenths % 10 == 5
    plural = _pick(["meters", "metres"], rng)
    unit = plural[:-1] if tenths == 10 else plural  # "1 meter", "1.5 meters"
    digits = f"{whole}" if tenths % 10 == 0 else f"{d:.1f}"
    options = [f"{digits} m", f"{digits} {unit}", f"{decimal_words(d)} {unit}"]
    if tenths == 10:
        options.append(f"a {unit}")
    if half:
        options.append(f"half a {plural[:-1]}" if whole == 0 else f"{integer_words(whole)} and a half {plural}")
    if half and whole == 1:
        options.append(f"a {plural[:-1]} and a half")
    if tenths < 10:
        options += [f"{tenths * 10} cm", f"{integer_words(tenths * 10)} centimeters"]
    return _pick(options, rng)


def angle_phrase(a: int, rng: np.random.Generator) -> str:
    """An angle in one of the number styles: "30 degrees", "30 deg", "30°", "thirty degrees", ..."""
    options = [f"{a} degrees", f"{a} deg", f"{a}°", f"{integer_words(a, rng)} degrees"]
    if a == 90:
        options.append("a quarter turn")
    return _pick(options, rng)


def phrasings(category: str, group: str) -> list[int]:
    """Template ids (indices into ``TEMPLATES[category]``) of one of ``GROUPS``."""
    if group not in GROUPS:
        raise ValueError(f"group must be one of {list(GROUPS)}, got {group!r}")
    start = 0
    for g in GROUPS:
        count = len(_GROUP_TEMPLATES[g][category])
        if g == group:
            return list(range(start, start + count))
        start += count
    raise AssertionError(group)


def render(category: str, task: dict, template: int, rng: np.random.Generator) -> str:
    """Fill template ``template`` of ``category`` with the task's parameters, and maybe a
    prefix and a suffix (dropped where the instruction would exceed ``MAX_WORDS``)."""
    text = TEMPLATES[category][template]
    fields = {
        "d": distance_phrase(task["distance"], rng) if "distance" in task else "",
        "a": angle_phrase(task["angle"], rng) if "angle" in task else "",
        "side": task.get("side", ""),
        "target": task.get("target", ""),
    }
    core = text.format(**fields)
    prefix = PREFIXES[int(rng.integers(len(PREFIXES)))]
    suffix = SUFFIXES[int(rng.integers(len(SUFFIXES)))]
    if suffix.strip() and suffix.strip() == prefix.strip(" ,"):
        suffix = ""
    full = f"{prefix}{core}{suffix}"
    return full if len(full.split()) <= MAX_WORDS else core
