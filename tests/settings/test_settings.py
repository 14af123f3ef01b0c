"""Where paths from settings may lead (settings.inside, plain_name, check_not_dangling)."""

from __future__ import annotations

import pytest

from icl_sumo.errors import ConfigError, IclError
from icl_sumo.settings import check_not_dangling, data_file, inside, plain_name


@pytest.mark.parametrize("relative,words", [
    ("../x", "'..' leads out of the folder"),
    ("a/../../x", "'..' leads out of the folder"),
    ("/etc/hostname", "it is an absolute path"),
    ("~/x", "it is an absolute path"),
])
def test_a_path_that_leaves_its_folder_is_refused_as_written(tmp_path, relative, words):
    with pytest.raises(ConfigError) as err:
        inside(tmp_path, relative, "gnss.ephemeris_file", root_name="the folder")
    assert str(err.value).startswith(f"gnss.ephemeris_file = {relative!r} is not allowed: {words}")


def test_links_inside_are_followed_and_loops_refused(tmp_path):
    outside = tmp_path / "shared.txt"
    outside.write_text("x")
    root = tmp_path / "data"
    (root / "gnss").mkdir(parents=True)
    (root / "gnss" / "f").symlink_to(outside)  # a folder of links to a shared copy
    assert inside(root, "gnss/f", "s", root_name="r") == outside
    (root / "a").symlink_to(root / "b")
    (root / "b").symlink_to(root / "a")
    with pytest.raises(ConfigError, match="is a loop of symbolic links"):
        inside(root, "a", "s", root_name="r")


def test_data_file_names_its_setting(tmp_path, monkeypatch):
    monkeypatch.setenv("ICL_SUMO_DATA", str(tmp_path))
    with pytest.raises(ConfigError, match=r"^host\.trajectory = '\.\./x\.csv' is not allowed"):
        data_file("../x.csv", "host.trajectory")
    with pytest.raises(IclError, match="data file not found"):
        data_file("spmd/x.csv", "host.trajectory")


@pytest.mark.parametrize("name", ["../x", "/abs", "a/b", ".hidden", "", "x" * 101, "a b"])
def test_names_that_become_folders_are_plain(name):
    with pytest.raises(ConfigError, match=r"is not allowed: expected a network folder, a plain name .*\(no '/', no '\.\.'\)"):
        plain_name(name, "network.name", "a network folder")
    assert plain_name("annarbor-2.v1", "network.name", "x") == "annarbor-2.v1"


def test_out_that_is_a_broken_link_or_a_loop(tmp_path):
    (tmp_path / "to_nothing").symlink_to(tmp_path / "nothing")
    with pytest.raises(IclError, match="is a symbolic link to .*nothing, which does not exist"):
        check_not_dangling(tmp_path / "to_nothing")
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    with pytest.raises(IclError, match="is a loop of symbolic links"):
        check_not_dangling(tmp_path / "a")
    with pytest.raises(IclError, match=r"a/run: .*/a is a loop of symbolic links"):  # a folder below the loop
        check_not_dangling(tmp_path / "a" / "run")
    check_not_dangling(tmp_path / "new")  # a path that does not exist yet is fine
    check_not_dangling(tmp_path)
