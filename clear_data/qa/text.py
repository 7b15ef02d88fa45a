"""Number formatting shared by the prompt and the answers, and its inverse."""

from __future__ import annotations

import re

NUMBER = r"-?\d+(?:\.\d+)?"  # what fmt writes
_NUMBER = re.compile(NUMBER)


def fmt(value: float, decimals: int) -> str:
    """Fixed decimals, no negative zero (``-0.0`` reads as a sign the data does not have)."""
    text = f"{float(value):.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def rounded(value: float, decimals: int) -> float:
    """The number ``fmt`` shows, as a float (what ``answer_numbers`` stores)."""
    return float(fmt(value, decimals)) + 0.0  # + 0.0 turns -0.0 into 0.0


def numbers_in(text: str) -> list[float]:
    return [float(m) for m in _NUMBER.findall(text)]
