"""Building blocks for configuration dataclasses.

Every section of a scenario is a frozen dataclass whose fields are declared with
:func:`param`, which records the allowed range or choices and a one-line doc. The
scenario loader (:mod:`icl_sumo.scenario`) validates TOML values and ``--set``
overrides against that metadata, so each module owns its own settings and their
defaults (which follow the paper) while validation lives in one place.

Example::

    @dataclass(frozen=True)
    class DsrcConfig:
        effective_range_m: float = param(150.0, lo=0.0, hi=100_000.0, doc="ER: the PDR is 0.7 up to here [m]")
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence


def param(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: Sequence[Any] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with a default, an allowed range or set of choices, and a doc.

    ``lo``/``hi`` are inclusive bounds for numbers (and for each element of a list).
    ``choices`` restricts a string (or each element of a list of strings).
    Mutable defaults (lists) are stored as tuples.
    """
    if isinstance(default, list):
        default = tuple(default)
    meta = {"lo": lo, "hi": hi, "choices": tuple(choices) if choices is not None else None, "doc": doc}
    return dataclasses.field(default=default, metadata=meta)


def shown(value: Any, limit: int = 120) -> str:
    """``repr(value)`` for a one-line message, cut to ``limit`` characters.

    An integer of more than 40 digits is described by its size instead (Python refuses to
    print one of more than 4300 digits, and no setting takes one anyway).
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 133:
        n = abs(value)
        digits = int((n.bit_length() - 1) * math.log10(2)) + 1  # the digits of 2^(bits-1), or one more
        digits += n >= 10**digits
        return f"<{'a negative' if value < 0 else 'an'} integer of {digits} digits>"
    try:
        text = repr(value)
    except ValueError:  # a list holding such an integer
        text = f"<a {type(value).__name__} holding an integer too long to print>"
    return text if len(text) <= limit else text[: limit - 3] + "..."
