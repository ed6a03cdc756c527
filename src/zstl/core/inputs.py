"""Reading what a user hands zstl, with bounds: text files, JSON and torch files.

Every reader bounds its work before it starts (a size cap read as at most ``limit + 1``
bytes, a nesting depth, a number of digits) and reports a bad input as one ``UserError``
naming the file or field and the problem, never a traceback:

* ``read_text``: at most ``limit`` bytes of UTF-8 text; ``/dev/zero`` is refused after
  ``limit + 1`` bytes, a non-UTF-8 byte by its offset;
* ``parse_json``: standard JSON only (no ``NaN`` or ``Infinity``), nested at most
  ``MAX_JSON_DEPTH`` deep, integers of at most ``MAX_INT_DIGITS`` digits;
* ``load_tensors``: ``torch.load(weights_only=True)``; a file holding pickled Python
  objects is refused without repeating torch's advice to turn ``weights_only`` off.
"""

from __future__ import annotations

import io
import json
import pickle
from pathlib import Path
from typing import Any

from zstl.core.errors import UserError

MIB = 1 << 20
MAX_JSON_DEPTH = 64
MAX_INT_DIGITS = 20
MAX_NUMBER_CHARS = 64


def read_bytes(path: Path, what: str, limit: int) -> bytes:
    """The bytes of ``path`` (at most ``limit``); ``UserError`` for a missing, unreadable or larger file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise UserError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise UserError(f"{what} {path} is a directory, not a file") from None
    except OSError as exc:
        raise UserError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise UserError(f"{what} {path} is larger than {_size(limit)}, the most zstl reads")
    return data


def decode(data: bytes, what: str) -> str:
    """``data`` as UTF-8 text; ``UserError`` naming the offset of the first byte that is not."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{what} is not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start}") from None


def read_text(path: Path, what: str, limit: int = MIB) -> str:
    """The UTF-8 text of ``path``, at most ``limit`` bytes."""
    return decode(read_bytes(path, what, limit), f"{what} {path}")


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {len(text.lstrip('-'))} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise ValueError(f"a number of {len(text)} characters (at most {MAX_NUMBER_CHARS})")
    return float(text)


def _constant(text: str) -> Any:
    raise ValueError(f"{text}, which is not JSON (numbers must be finite)")


def json_depth(value: Any) -> int:
    """How deeply ``value``'s lists and dicts nest (a scalar: 0), without recursion."""
    depth, level = 0, [(value, 1)]
    while level:
        item, d = level.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is not None:
            depth = max(depth, d)
            level.extend((child, d + 1) for child in children)
    return depth


def parse_json(text: str, what: str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse ``text`` as bounded JSON; ``UserError`` naming ``what`` and the problem."""
    try:
        value = json.loads(text, parse_int=_int, parse_float=_float, parse_constant=_constant)
    except RecursionError:
        raise UserError(f"{what} is nested too deeply (at most {max_depth} levels)") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{what} is not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})") from None
    except ValueError as exc:
        raise UserError(f"{what} holds {exc}") from None
    if json_depth(value) > max_depth:
        raise UserError(f"{what} is nested too deeply (at most {max_depth} levels)")
    return value


def load_tensors(data: bytes, what: str, expected: str) -> Any:
    """``torch.load(weights_only=True)`` of ``data``, the bytes of ``what`` (which should be
    ``expected``, e.g. "a zstl checkpoint"); ``UserError`` for anything torch can't read so."""
    import torch

    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:  # torch's text advises turning weights_only off: never repeat it
        if "global" not in str(exc).lower():
            raise UserError(f"cannot read {what}: it is not a torch file") from None
        raise UserError(
            f"{what} is not {expected}: it holds pickled Python objects, which zstl refuses to load; "
            "it must not be loaded with weights_only turned off, which would run its code"
        ) from None
    except Exception as exc:  # torch raises many unrelated types for a damaged or foreign file
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise UserError(f"cannot read {what}: it is not a torch file ({exc.__class__.__name__}: {reason})") from None


def _size(n: int) -> str:
    return f"{n / MIB:g} MiB" if n >= MIB else f"{n} bytes"
