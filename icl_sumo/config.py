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
from typing import Any, Callable, Sequence


class Choices(Sequence):
    """Choices read when a setting is checked: ``names()`` of a registry that may grow (the
    mechanisms, the fusion rules), not a copy taken when the settings were declared."""

    def __init__(self, names: Callable[[], Sequence[Any]]) -> None:
        self._names = names

    def __getitem__(self, i):
        return tuple(self._names())[i]

    def __len__(self) -> int:
        return len(tuple(self._names()))

    def __contains__(self, value: object) -> bool:
        return value in tuple(self._names())

    def __iter__(self):
        return iter(tuple(self._names()))

    def __repr__(self) -> str:
        return f"Choices({tuple(self._names())!r})"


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
    ``choices`` restricts a string (or each element of a list of strings); a
    :class:`Choices` is kept as it is (read at each check), any other sequence as a tuple.
    Mutable defaults (lists) are stored as tuples.
    """
    if isinstance(default, list):
        default = tuple(default)
    if choices is not None and not isinstance(choices, Choices):
        choices = tuple(choices)
    meta = {"lo": lo, "hi": hi, "choices": choices, "doc": doc}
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


def toml_value(value: Any) -> str:
    """``value`` as TOML on one line, the right-hand side of a ``--set`` (lists as
    ``[a, b]``, tables as ``{k = v}``, scalars as tomli_w writes them). TypeError for a
    value TOML cannot hold."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    import tomli_w

    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def toml_text(value: Any) -> str:
    """A list or table value as a user wrote it (TOML inline: ``["raw"]``, ``{a = 1}``),
    for messages; other values as :func:`shown` gives them."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return str(value).lower()
    return shown(value)
