"""Names from the data reach every report as literal text (issue 24, item 5): matplotlib mathtext in a name draws
as written, markdown and HTML in a name read as written in report.md, comparison.md and sweep.md, and a CSV
cell that a spreadsheet would run as a formula is neutralised; and an error line is cut to a sane length."""

from __future__ import annotations

import csv
import html
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
from markdown_it import MarkdownIt  # noqa: E402
from matplotlib.text import Text  # noqa: E402
from test_report import make_run  # noqa: E402
from test_sweep import _config, _job  # noqa: E402

from alsl_cli.cli import commands  # noqa: E402
from alsl_cli.pipeline.errors import ConfigError  # noqa: E402
from alsl_cli.reports import (  # noqa: E402
    document,
    report,
    style,  # noqa: E402
)
from alsl_cli.reports.compare import write_comparison  # noqa: E402
from alsl_cli.reports.sweep import write_sweep  # noqa: E402

pytestmark = pytest.mark.kernel_free

MATH = r"$\frac ^$"                             # matplotlib's mathtext refuses it: ValueError "\frac ^"
HTML = '<img src=x onerror="alert(1)">'           # raw HTML in markdown
# one name holding all three: a formula for a spreadsheet (its leading =), mathtext and HTML
NAME = "=SUM(1+2)*" + MATH + HTML


def _runs(folder: Path, name: str) -> list[Path]:
    """Two seeds of a run whose method, scenario and an obstacle are called `name`."""
    dirs = []
    for seed in (0, 1):
        run_dir = folder / f"run-s{seed}"
        make_run(run_dir, n=20, seed=seed, method=name, scenario=name, rename={"UAV-1": name})
        dirs.append(run_dir)
    return dirs


def _sweep(folder: Path, name: str) -> Path:
    """A sweep of method.lam over two values (negative: -0.3 is a number in the CSV), its runs named `name`."""
    for lam in ("-0.3", "0.5"):
        job = _job(folder, f"lam{lam}", ["method=alsl", f"method.lam={lam}", "seed=0"])
        make_run(job, n=20, seed=0, method=name, scenario=name, rename={"UAV-1": name},
                 summary_extra={"config": _config(0, method__lam=float(lam))})
    return folder


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The run report, the comparison and the sweep report of runs whose names are NAME: each markdown file."""
    base = tmp_path_factory.mktemp("names")
    runs = _runs(base / "runs", NAME)
    return {"report": report.write_report(runs[0], base / "out-report"),
            "compare": write_comparison(base / "runs", base / "out-compare"),
            "sweep": write_sweep(_sweep(base / "sweep", NAME), base / "out-sweep")}


def test_a_mathtext_name_is_drawn_as_written_in_every_report(written: dict[str, Path]) -> None:
    """A method, scenario and obstacle whose name holds $\\frac ^$ stopped each report (exit 70, ValueError); now
    every report writes its figures, and the text matplotlib draws for a name is the name itself, not mathtext."""
    for kind, md in written.items():
        assert list(md.parent.glob("*.png")), kind
    drawn, is_math = Text(0, 0, style.literal(MATH))._preprocess_math(style.literal(MATH))
    assert (drawn, is_math) == (MATH, False)
    assert Text(0, 0, style.literal(r"a\$b"))._preprocess_math(style.literal(r"a\$b")) == (r"a\$b", False)


def test_html_and_markdown_in_names_read_as_written_in_every_markdown(written: dict[str, Path]) -> None:
    """report.md, comparison.md and sweep.md rendered by a CommonMark renderer hold no HTML element from a name:
    the name's text shows as written (escaped), in headings, paragraphs and table cells."""
    renderer = MarkdownIt("commonmark").enable("table")
    for kind, md in written.items():
        page = renderer.render(md.read_text())
        assert "<img src=x" not in page, kind
        assert "&lt;img src=x onerror=&quot;alert(1)&quot;&gt;" in page, kind


@pytest.mark.parametrize("text", ["**b**", "_i_", "`c`", "[l](javascript:x)", "![i](http://t/x.png)", "a|b",
                                  "# h", "> q", "- li", "1. li", "&amp;", "x\n<b>y</b>", "~~s~~", "a\\", "<http://t>",
                                  "[d]: http://t", "a *b* c", "__init__"])
def test_a_table_cell_and_a_heading_read_exactly_as_written(text: str) -> None:
    """Every markdown construct in a name (emphasis, code, links, images, entities, block starts, a line break)
    renders as its own text in a table cell, and in a heading (a line break as a space); only the two marks of
    the inline markup (``**bold**``, `code`) keep their meaning in a heading, as in report.html."""
    markup = "**" in text or "`" in text
    md = document.render_markdown([document.Heading(text, 2), document.Table(("name",), ((text,),))])
    page = MarkdownIt("commonmark").enable("table").enable("strikethrough").render(md)
    assert page.count(html.escape(text.replace("\n", " "), quote=False)) == 1 + (not markup), page


@pytest.mark.parametrize("markup", [False, True])
def test_a_dollar_in_a_name_starts_no_math(markup: bool) -> None:
    """GitHub renders $...$ in markdown as math: a name's $ reaches markdown escaped (each $ follows a backslash),
    in a cell and in a block's text; CommonMark still shows it as written."""
    md = document.md_text("cost $x^2$ and $$y$$", markup)
    assert re.search(r"(?<!\\)\$", md) is None, md
    assert MarkdownIt("commonmark").render(md).strip() == "<p>cost $x^2$ and $$y$$</p>"


def test_a_text_cell_that_a_spreadsheet_would_run_is_neutralised(written: dict[str, Path]) -> None:
    """comparison.csv and sweep.csv: a method called =SUM(...) is written '=SUM(...), the override value -0.3
    stays the number -0.3, numbers stay numbers."""
    for kind, stem in (("compare", "comparison"), ("sweep", "sweep")):
        rows = list(csv.DictReader((written[kind].parent / f"{stem}.csv").open()))
        assert {r["method"] for r in rows} == {"'" + NAME}, kind
        assert {r["scenario"] for r in rows} == {"'" + NAME}, kind
        float(rows[0]["rmse"])
    rows = list(csv.DictReader((written["sweep"].parent / "sweep.csv").open()))
    assert sorted(r["method.lam"] for r in rows) == ["-0.3", "0.5"]
    for value in ("=1+2", "+A1", "-x", "-1+A1", "@SUM(A1)", "\tx", "\rx"):
        assert document.csv_text(value) == "'" + value
    for value in (-0.3, "-0.3", "+1e-3", "-inf", "uav3", 7):
        assert document.csv_text(value) == value


def test_an_error_line_is_cut_saying_how_much(capsys) -> None:
    """An error naming 60,000 unknown keys was a 1.8 MB line; now the one line is cut to ERROR_LINE_LIMIT
    characters and says how many more there were."""
    message = "unknown keys: " + ", ".join(f"key{i}" for i in range(60_000))
    with pytest.raises(SystemExit) as stop:
        commands.fail("check-config", ConfigError(message))
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    full = f"alsl check-config: error: {message}"
    assert err.startswith(full[:commands.ERROR_LINE_LIMIT])
    assert err.rstrip("\n").endswith(f"({len(full) - commands.ERROR_LINE_LIMIT} more characters cut)")
    assert len(err) < commands.ERROR_LINE_LIMIT + 60
    assert commands.cut_line("short") == "short"


def test_a_name_starting_with_an_underscore_stays_in_the_legend(tmp_path: Path) -> None:
    """matplotlib leaves a label starting with "_" out of a legend: an obstacle called _x was missing from the
    snapshots' legend; now it is there, drawn as _x (after a zero-width space)."""
    from alsl_cli.reports import figures
    from alsl_cli.reports.rundata import load_run

    make_run(tmp_path / "r", n=40, rename={"UAV-1": "_x"})
    fig = figures._snapshot_figure(load_run(tmp_path / "r"))
    shown = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    plt.close(fig)   # other tests count the open figures
    assert "\u200b_x" in shown and "UAV-2" in shown
