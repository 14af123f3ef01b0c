"""Building blocks of the settings dataclasses: ``param`` metadata, live ``Choices``, ``shown``."""

from __future__ import annotations

import dataclasses

import pytest

from icl_sumo.config import Choices, param, shown


@dataclasses.dataclass(frozen=True)
class _Demo:
    range_m: float = param(150.0, lo=0.0, hi=1000.0, doc="how far [m]")
    names: tuple = param(["a", "b"], choices=["a", "b", "c"], doc="some names")


def test_param_records_range_choices_and_doc_and_freezes_list_defaults():
    f = {x.name: x for x in dataclasses.fields(_Demo)}
    assert f["range_m"].metadata == {"lo": 0.0, "hi": 1000.0, "choices": None, "doc": "how far [m]"}
    assert f["names"].metadata["choices"] == ("a", "b", "c")
    demo = _Demo()
    assert demo.names == ("a", "b") and isinstance(demo.names, tuple)  # a list default becomes a tuple
    assert _Demo().names is demo.names  # shared, and immutable, so safe to share


def test_choices_are_read_at_each_check_from_a_registry_that_grows():
    registry = ["x"]
    c = Choices(lambda: registry)
    f = dataclasses.fields(dataclasses.make_dataclass("D", [("m", str, param("x", choices=c))]))[0]
    assert f.metadata["choices"] is c  # kept, not copied
    assert "y" not in c and len(c) == 1
    registry.append("y")
    assert "y" in c and list(c) == ["x", "y"] and c[1] == "y" and len(c) == 2
    assert repr(c) == "Choices(('x', 'y'))"


@pytest.mark.parametrize("value, text", [
    (12, "12"),
    ("abc", "'abc'"),
    ("x" * 200, "'" + "x" * 116 + "..."),
    (10**50, "<an integer of 51 digits>"),
    (-(10**99), "<a negative integer of 100 digits>"),
    (10**40, "10000000000000000000000000000000000000000"),  # 41 digits still print
    (True, "True"),
])
def test_shown_is_one_short_line(value, text):
    assert shown(value) == text and len(shown(value)) <= 120


def test_shown_of_a_list_holding_an_integer_too_long_to_print():
    assert shown([1, 10**5000]) == "<a list holding an integer too long to print>"
    assert shown("y" * 50, limit=10) == "'yyyyyy..."
