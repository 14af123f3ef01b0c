"""Every reader of settings/files.py fed malformed variants of its input: each ends in one
DataError line that names the file and what is wrong, or in the right result."""

from __future__ import annotations

import pandas as pd
import pytest

from icl_sumo.errors import DataError
from icl_sumo.settings.files import read_header, read_json, read_table, read_text, read_toml


def _loop(tmp_path):
    a, b = tmp_path / "loopA", tmp_path / "loopB"
    a.symlink_to(b)
    b.symlink_to(a)
    return a


#: (name, how the file is made, the words the message must hold); every reader gets each
COMMON = [
    ("missing", lambda p: None, "does not exist"),
    ("a folder", lambda p: p.mkdir(), "is a folder"),
    ("not UTF-8", lambda p: p.write_bytes(b"caf\xe9 = 1\n"), "not UTF-8 text (byte 0xe9 at offset 3)"),
]


def _made(tmp_path, make):
    path = tmp_path / "f"
    make(path)
    return path


@pytest.mark.parametrize("reader", [read_text, read_json, read_toml, read_table, read_header])
@pytest.mark.parametrize("name,make,words", COMMON, ids=[c[0] for c in COMMON])
def test_every_reader_names_the_file_and_the_problem(tmp_path, reader, name, make, words):
    path = _made(tmp_path, make)
    if name == "not UTF-8" and reader in (read_table, read_header):
        words = "not a CSV table"  # pandas reads the bytes itself
    with pytest.raises(DataError) as err:
        reader(path, "the thing")
    msg = str(err.value)
    assert "\n" not in msg and f"the thing {path}" in msg and words in msg, msg


@pytest.mark.parametrize("reader", [read_text, read_json, read_table])
def test_a_loop_of_links_is_named(tmp_path, reader):
    with pytest.raises(DataError, match="loop of symbolic links"):
        reader(_loop(tmp_path))


@pytest.mark.parametrize("text,words", [
    ("", "is empty"),
    ("   \n", "is empty"),
    ('{"status": "compl', "is not valid JSON"),
    ("[1, 2]", "holds a list where a table (JSON object) belongs"),
    ('"complete"', "holds a str where a table"),
    ("null", "holds null where a table"),
])
def test_json_of_any_shape(tmp_path, text, words):
    path = tmp_path / "manifest.json"
    path.write_text(text)
    with pytest.raises(DataError, match=words.replace("(", r"\(").replace(")", r"\)")):
        read_json(path)


def test_json_with_a_bom_and_the_right_shape_is_read(tmp_path):
    path = tmp_path / "m.json"
    path.write_bytes(b'\xef\xbb\xbf{"status": "complete"}')
    assert read_json(path) == {"status": "complete"}
    path.write_text("[1]")
    assert read_json(path, expect=list) == [1]


def test_toml_cut_short_and_with_a_bom(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[sumo]\nduration_s = ")
    with pytest.raises(DataError, match="is not valid TOML"):
        read_toml(path)
    path.write_bytes(b"\xef\xbb\xbf[sumo]\nduration_s = 5\n")
    assert read_toml(path) == {"sumo": {"duration_s": 5}}


@pytest.mark.parametrize("text,kw,words", [
    ("", {}, "is not a CSV table"),
    ("a,b\n1,2\n", {"columns": ("a", "c")}, "lacks the column(s) c"),
    ("x_m,y_m\n1.5,2\n3,oops\n", {"numeric": ("x_m", "y_m")}, "column y_m holds 'oops' in data row 2, not a number"),
    ("a,b\n", {"allow_empty": False}, "has a header but no rows"),
    ('a,b\n"1,2\n', {}, "CSV table (Error tokenizing data"),
])
def test_csv_of_any_shape(tmp_path, text, kw, words):
    path = tmp_path / "vehicles.csv"
    path.write_text(text)
    with pytest.raises(DataError) as err:
        read_table(path, "the run's table", **kw)
    assert words in str(err.value) and str(path) in str(err.value), err.value


def test_csv_numbers_are_numbers_and_empty_cells_nan(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("vehicle_id,x_m,y_m\n007,1.5,\n8,2,3\n")
    t = read_table(path, columns=("vehicle_id", "x_m"), numeric=("x_m", "y_m"), dtype={"vehicle_id": str})
    assert list(t["vehicle_id"]) == ["007", "8"]
    assert t["x_m"].tolist() == [1.5, 2.0] and pd.isna(t["y_m"][0]) and t["y_m"][1] == 3.0
    assert read_table(path, usecols=["x_m", "nope"]).columns.tolist() == ["x_m"]
    assert read_header(path) == ["vehicle_id", "x_m", "y_m"]


def test_unreadable_file_is_named(tmp_path, monkeypatch):
    """A file the process may not read (simulated: as root every file is readable, and CI
    runs as root)."""
    path = tmp_path / "f.json"
    path.write_text("{}")

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(path), "read_bytes", denied)
    with pytest.raises(DataError, match="Permission denied"):
        read_json(path)
