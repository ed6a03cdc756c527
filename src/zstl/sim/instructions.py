"""Templated natural-language instructions for the eleven categories.

Each category has several phrasings. The last ``held_out`` phrasings of every
category never appear in train, val or test: they form the ``zs_instructions`` set.
Distances and angles are written as digits or number words; optional prefixes and
suffixes add variety. Every instruction has 1 to 12 words.
"""

from __future__ import annotations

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

TEMPLATES: dict[str, tuple[str, ...]] = {
    "forward": (
        "move forward {d}",
        "go forward {d}",
        "drive ahead {d}",
        "go straight for {d}",
        "advance {d}",
        "head forward {d}",
        "roll forward {d}",
        "proceed {d} straight ahead",
    ),
    "backward": (
        "move backward {d}",
        "back up {d}",
        "reverse {d}",
        "go backwards {d}",
        "drive back {d}",
        "retreat {d}",
        "roll back {d}",
    ),
    "turn_left": (
        "turn left {a}",
        "rotate left {a}",
        "turn {a} to the left",
        "spin left {a}",
        "rotate {a} counterclockwise",
        "pivot left by {a}",
        "yaw left {a}",
    ),
    "turn_right": (
        "turn right {a}",
        "rotate right {a}",
        "turn {a} to the right",
        "spin right {a}",
        "rotate {a} clockwise",
        "pivot right by {a}",
        "yaw right {a}",
    ),
    "turn_around": (
        "turn around",
        "do a u-turn in place",
        "face the other way",
        "spin around",
        "rotate half a circle",
        "about face",
        "reverse your heading",
    ),
    "stop": (
        "stop",
        "halt",
        "stay where you are",
        "do not move",
        "hold your position",
        "freeze",
        "remain still",
    ),
    "forward_then_turn": (
        "go forward {d} then turn {side}",
        "move ahead {d} and turn {side}",
        "drive {d} forward then go {side}",
        "advance {d} before turning {side}",
        "travel {d} straight then turn to the {side}",
        "after {d} forward turn {side}",
        "head {d} forward and then face {side}",
    ),
    "approach": (
        "drive up to the {target} and stop",
        "approach the {target} ahead",
        "go to the {target} in front",
        "move toward the {target} and halt",
        "get close to the {target}",
        "advance until the {target}",
        "close in on the {target} ahead",
    ),
    "follow_corridor": (
        "follow the corridor",
        "go down the hallway",
        "keep following the corridor",
        "drive along the hallway",
        "continue through the corridor",
        "stay in the hallway and keep going",
        "navigate along the passage",
    ),
    "take_opening": (
        "take the next {side}",
        "turn into the next opening on the {side}",
        "take the next {side} turn",
        "go into the next {side} opening",
        "enter the next passage on your {side}",
        "use the next {side} exit",
        "pick the next opening to the {side}",
    ),
    "go_around": (
        "go around the obstacle ahead",
        "avoid the obstacle in front",
        "pass the obstacle ahead",
        "steer around the thing in front",
        "get past the obstacle",
        "drive around the object ahead",
        "bypass the obstacle in your path",
    ),
}

PREFIXES = ("", "", "", "please ", "now ", "robot, ", "okay ")
SUFFIXES = ("", "", "", " please", " now", " carefully", " immediately")

_NUMBER_WORDS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five"}
_ANGLE_WORDS = {45: "forty five", 90: "ninety", 135: "one hundred thirty five", 180: "one hundred eighty"}

MAX_WORDS = 12


def distance_phrase(d: float, rng: np.random.Generator) -> str:
    """'2 meters', '2 m', 'two meters', 'one and a half meters', ..."""
    whole, half = int(d), abs(d - int(d) - 0.5) < 1e-9
    style = int(rng.integers(3))
    if style == 0:
        return f"{d:g} meters" if d != 1 else "1 meter"
    if style == 1:
        return f"{d:g} m"
    if half:
        return "half a meter" if whole == 0 else f"{_NUMBER_WORDS[whole]} and a half meters"
    return "one meter" if whole == 1 else f"{_NUMBER_WORDS[whole]} meters"


def angle_phrase(a: int, rng: np.random.Generator) -> str:
    style = int(rng.integers(3))
    if style == 0:
        return f"{a} degrees"
    if style == 1:
        return f"{_ANGLE_WORDS[a]} degrees"
    return f"{a} deg"


def phrasings(category: str, held_out: int, zero_shot: bool) -> list[int]:
    """Indices of the templates usable in the main set or, with ``zero_shot``, the held-out ones."""
    n = len(TEMPLATES[category])
    return list(range(n - held_out, n)) if zero_shot else list(range(n - held_out))


def render(category: str, task: dict, template: int, rng: np.random.Generator) -> str:
    """Fill template ``template`` of ``category`` with the task's parameters."""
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
