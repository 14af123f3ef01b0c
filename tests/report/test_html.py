"""``icl_sumo report DIR``: one self-contained report.html of a run, sweep or study folder,
checked with html.parser on a tiny real run (crossroad4, Plymouth network) and on sweep
and study folders assembled from copies of it."""

from __future__ import annotations

import base64
import json
import shutil
from html.parser import HTMLParser

import pytest

from icl_sumo.cli import main
from icl_sumo.constants import OSM_ATTRIBUTION
from icl_sumo.errors import IclError
from icl_sumo.report.html import markdown_html, write_report
from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = str(PROJECT_ROOT / "scenarios" / "crossroad4")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class Page(HTMLParser):
    """What a report is made of: images, tables (rows of cells), figure captions, text."""

    def __init__(self, text: str):
        super().__init__()
        self.images, self.tables, self.captions, self.pre, self.text = [], [], 0, [], []
        self._in_cell = self._in_pre = False
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs)
        elif tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self.tables[-1][-1].append("")
            self._in_cell = True
        elif tag == "figcaption":
            self.captions += 1
        elif tag == "pre":
            self._in_pre = True
            self.pre.append("")
        elif tag in ("script", "link"):
            raise AssertionError(f"a self-contained report has no <{tag}>")

    def handle_endtag(self, tag):
        self._in_cell = False if tag in ("td", "th") else self._in_cell
        self._in_pre = False if tag == "pre" else self._in_pre

    def handle_data(self, data):
        self.text.append(data)
        if self._in_cell:
            self.tables[-1][-1][-1] += data
        if self._in_pre:
            self.pre[-1] += data

    def cells(self) -> set[str]:
        return {c.strip() for t in self.tables for r in t for c in r}


def _check_page(path) -> Page:
    """Every figure an embedded PNG that decodes, with alt text and a caption; every table
    with rows; the attribution on the page."""
    page = Page(path.read_text(encoding="utf-8"))
    assert page.images, "no figures"
    for img in page.images:
        prefix = "data:image/png;base64,"
        assert img["src"].startswith(prefix) and img.get("alt")
        assert base64.b64decode(img["src"][len(prefix):], validate=True).startswith(PNG_MAGIC)
    assert page.captions == len(page.images)
    assert page.tables and all(len(t) >= 1 and all(len(r) >= 1 for r in t) for t in page.tables)
    assert OSM_ATTRIBUTION in "".join(page.text) and "ODbL" in "".join(page.text)
    return page


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, net_cache):
    """A 3-s crossroad4 run with raw and centralized (about 5 s)."""
    out = tmp_path_factory.mktemp("report") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ICL_SUMO_CACHE", str(net_cache))
        rc = main(["run", CROSSROAD, "--out", str(out), "--no-progress", "--duration", "3",
                   "--set", 'estimation.mechanisms=["raw","centralized"]'])
    assert rc == 0
    return out


def _copy(run, dest):
    shutil.copytree(run, dest, ignore=shutil.ignore_patterns("report.html", "error_map.png"))
    return dest


def _fake_sweep(run, folder):
    """A sweep folder of two copies of the run (a sweep's files, made by hand)."""
    folder.mkdir()
    _copy(run, folder / "alpha0.2_seed1")
    _copy(run, folder / "alpha0.5_seed1")
    (folder / "sweep.json").write_text(json.dumps({"grid": {"icl.alpha": [0.2, 0.5]}, "seeds": [1],
                                                   "overrides": [], "penetrations": [], "scenario": CROSSROAD}))
    (folder / "sweep_stats.md").write_text(
        "| icl.alpha | mechanism | rmse_m | seeds |\n|---|---|---|---|\n| 0.2 | raw | 2.99 [1.0, 4.0] | 1 |\n"
        "| 0.5 | centralized | 1.24 [0.9, 1.5] | 1 |\n\nMean over seeds [95 % t-interval over seeds].\n")
    shutil.copy(run / "error_cdf.png", folder / "sweep_ci.png")
    return folder


def test_run_report_embeds_figures_tables_settings_and_map(tiny_run, net_cache, monkeypatch):
    monkeypatch.setenv("ICL_SUMO_CACHE", str(net_cache))
    out = write_report(tiny_run)
    assert out == tiny_run / "report.html"
    page = _check_page(out)
    assert not (tiny_run / "error_map.png").exists()  # the map is in the page only: the report writes no run file
    alts = [img["alt"] for img in page.images]
    assert alts[0] == "error_map.png" and {"error_cdf.png", "dsrc_pdr.png", "calibration.png"} <= set(alts)
    assert {"raw", "centralized", "complete", "crossroad4", "libsumo"} <= page.cells()
    assert {"coverage50", "coverage68", "coverage95", "coverage99"} <= page.cells()  # the overall table's columns
    assert any("[network]" in p and 'name = "plymouth"' in p for p in page.pre)  # the resolved scenario
    assert "Run status: complete" in "".join(page.text)


def test_incomplete_run_is_flagged_and_a_missing_network_leaves_out_the_roads(tiny_run, tmp_path):
    run = _copy(tiny_run, tmp_path / "run")
    manifest = json.loads((run / "manifest.json").read_text())
    (run / "manifest.json").write_text(json.dumps(manifest | {"status": "interrupted"}))
    config = (run / "config.toml").read_text().replace('name = "plymouth"', 'name = "no_such_network"')
    (run / "config.toml").write_text(config)
    text = "".join(_check_page(write_report(run, tmp_path / "r.html")).text)
    assert "INTERRUPTED" in text and "did not complete" in text
    assert "The network could not be loaded" in text and not (run / "error_map.png").exists()


def test_a_network_not_in_the_cache_is_not_built_and_the_map_has_no_roads(tiny_run, tmp_path, monkeypatch):
    """The report builds nothing: with the run's network missing from the cache it draws
    the vehicles without the roads, says so, and leaves the cache as it was."""
    run = _copy(tiny_run, tmp_path / "run")
    empty = tmp_path / "cache"
    empty.mkdir()
    monkeypatch.setenv("ICL_SUMO_CACHE", str(empty))
    page = _check_page(write_report(run, tmp_path / "r.html"))
    assert [img["alt"] for img in page.images][0] == "error_map.png"
    assert "is not in the cache" in "".join(page.text)
    assert list(empty.iterdir()) == [] and not (run / "error_map.png").exists()


def test_sweep_and_study_reports(tiny_run, tmp_path):
    sweep = _fake_sweep(tiny_run, tmp_path / "sweep")
    page = _check_page(write_report(sweep))
    assert {"alpha0.2_seed1", "alpha0.5_seed1", "2.99 [1.0, 4.0]"} <= page.cells()
    assert "2 runs, all complete." in "".join(page.text)

    study = tmp_path / "study"
    study.mkdir()
    shutil.move(str(sweep), study / "arm_a")
    (study / "study.json").write_text(json.dumps({"name": "tiny", "description": "two arms <of one>",
                                                  "seeds": [1], "scenario": CROSSROAD}))
    (study / "study_table.md").write_text("| arm | rmse_m |\n|---|---|\n| arm_a | 1.0 [0.5, 1.5] |\n")
    shutil.copy(tiny_run / "error_cdf.png", study / "study_rmse.png")
    page = _check_page(write_report(study))
    assert {"tiny", "arm_a", "1.0 [0.5, 1.5]", "alpha0.2_seed1"} <= page.cells()
    assert "two arms <of one>" in "".join(page.text)  # escaped in the file, text again when parsed
    assert {img["alt"] for img in page.images} == {"study_rmse.png", "sweep_ci.png"}


def test_markdown_tables_are_escaped():
    out = markdown_html("# Title\n\n| a | b \\| c |\n|:--|--:|\n| <x> | 1 |\n\nnote & more\n")
    assert "<th>b | c</th>" in out and "&lt;x&gt;" in out and "<x>" not in out
    assert "<h3>Title</h3>" in out and "<p>note &amp; more</p>" in out


def test_other_folders_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(IclError, match="is not a run, sweep or study folder .*give a folder written by run"):
        write_report(tmp_path)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_out_never_overwrites_what_is_not_a_report(tiny_run, tmp_path):
    """--out refuses the run's own files, non-HTML paths and files it did not write; an
    earlier report is replaced."""
    run = _copy(tiny_run, tmp_path / "run")
    before = (run / "manifest.json").read_bytes()
    with pytest.raises(IclError, match="ending in .html"):
        write_report(run, run / "manifest.json")
    other = tmp_path / "notes.html"
    other.write_text("<html>my notes</html>")
    with pytest.raises(IclError, match="not a report written by icl_sumo"):
        write_report(run, other)
    assert (run / "manifest.json").read_bytes() == before and other.read_text() == "<html>my notes</html>"
    first = write_report(run, tmp_path / "r.html")
    assert write_report(run, first) == first  # a report of its own is replaced


def test_set_aside_attempts_are_not_counted_as_runs_and_missing_ones_are(tiny_run, tmp_path):
    sweep = _fake_sweep(tiny_run, tmp_path / "sweep")
    aside = _copy(tiny_run, sweep / "alpha0.5_seed1.unfinished-1")
    manifest = json.loads((aside / "manifest.json").read_text())
    (aside / "manifest.json").write_text(json.dumps(manifest | {"status": "interrupted"}))
    text = "".join(_check_page(write_report(sweep)).text)
    assert "2 runs, all complete." in text and "alpha0.5_seed1.unfinished-1" in text
    shutil.rmtree(sweep / "alpha0.2_seed1")
    text = "".join(_check_page(write_report(sweep)).text)
    assert "1 of the grid's 2 runs have no folder" in text


def test_a_run_of_odd_files_gives_a_report_that_says_what_is_wrong(tiny_run, tmp_path, net_cache, monkeypatch):
    """Non-numeric positions in vehicles.csv, manifest entries of the wrong type, a
    summary of another shape: the report is written and names each, no traceback."""
    monkeypatch.setenv("ICL_SUMO_CACHE", str(net_cache))
    run = _copy(tiny_run, tmp_path / "run")
    table = (run / "vehicles.csv").read_text().splitlines()
    head = table[0].split(",")
    row = table[3].split(",")
    row[head.index("x_m")] = "abc"
    table[3] = ",".join(row)
    (run / "vehicles.csv").write_text("\n".join(table) + "\n")
    manifest = json.loads((run / "manifest.json").read_text())
    (run / "manifest.json").write_text(json.dumps(manifest | {"filters": ["a", "b"], "component_seeds": 7,
                                                               "dsrc": "lost"}))
    text = "".join(_check_page(write_report(run, tmp_path / "r.html")).text)
    assert "No error map" in text and "column x_m holds 'abc' in data row 3, not a number" in text
    assert "manifest.json is damaged" in text and "filters is list" in text and "component_seeds is int" in text
    (run / "summary.csv").write_text("a,b\n1,2\n")
    assert "summary.csv is unreadable" in "".join(_check_page(write_report(run, tmp_path / "r2.html")).text)


@pytest.mark.parametrize("text", ["[1, 2]", "", '{"status": "comp'])
def test_a_manifest_that_is_no_table_is_one_line(tiny_run, tmp_path, text):
    run = _copy(tiny_run, tmp_path / "run")
    (run / "manifest.json").write_text(text)
    with pytest.raises(IclError, match=r"manifest\.json .*; give a folder whose manifest\.json was fully written"):
        write_report(run, tmp_path / "r.html")


def test_a_sweep_summary_with_text_in_its_statistics_is_said(tiny_run, tmp_path):
    sweep = _fake_sweep(tiny_run, tmp_path / "sweep")
    (sweep / "sweep_summary.csv").write_text("icl.alpha,seed,mechanism,rmse_m\n0.2,1,raw,1.5\n0.5,1,raw,lots\n")
    text = "".join(_check_page(write_report(sweep)).text)
    assert "column rmse_m holds 'lots' in data row 2, not a number" in text
