"""The run report read first (issue 12, item 4): the headline above the figures, collisions in red, the run's own
overrides and commit, forgetting as one table, every term defined once, snapshot times within the recorded run."""

from __future__ import annotations

import html
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from conftest import alsl, assert_ok  # noqa: E402
from test_report import make_run  # noqa: E402

from alsl_cli.pipeline.artifacts import read_artifact  # noqa: E402
from alsl_cli.reports import blocks as rblocks  # noqa: E402
from alsl_cli.reports import document, report  # noqa: E402
from alsl_cli.reports import figures as rfigures  # noqa: E402
from alsl_cli.reports import rundata as rdata  # noqa: E402

OVERRIDE = "method.critic_rate=0.777"   # distinctive: no default or preset has this value


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One real short online run through the CLI (no bank needed) and its full report: (run folder, report.md)."""
    base = tmp_path_factory.mktemp("real")
    assert_ok(alsl(["online-run", "method=no_memory", "scenario.horizon=0.6", "scenario.dt=0.01", OVERRIDE,
                    "run.name=headline", "progress=false", f"store.root={base}"], base))
    run_dir = base / "online" / "headline"
    return run_dir, report.write_report(run_dir, base / "reports" / "headline")


def _blocks(run_dir: Path) -> list[document.Block]:
    """The run report's blocks without its figures (renderable without drawing them)."""
    return [b for b in report._run_blocks(rdata.load_run(run_dir)) if not isinstance(b, document.Image)]


def _headline_md(text: str) -> list[str]:
    """The headline's lines of report.md: the bullet lines above the first heading after the title."""
    head = text.split("\n## ")[0]
    return [line for line in head.splitlines() if line.startswith("- **")]


def _fact(lines: list[str], label: str) -> str:
    found = [line for line in lines if line.startswith(f"- **{label}:** ")]
    assert len(found) == 1, (label, lines)
    return found[0][len(f"- **{label}:** "):]


def _page_text(page: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", page.split("<body>")[1]))


def test_headline_precedes_the_figures_and_the_tables(real: tuple[Path, Path]) -> None:
    _, md = real
    text = md.read_text()
    lines = text.splitlines()
    assert lines[0] == "# Run report: headline" and lines[2].startswith("- **status:** complete")
    labels = [line.split(":**")[0][4:] for line in _headline_md(text)]
    assert labels[:7] == ["status", "run", "duration", "collisions", "min clearance", "RMSE", "HJB"]
    assert {"overrides", "code"} <= set(labels)
    first_figure, first_table = text.index("!["), text.index("\n| ")
    assert text.index("- **overrides:**") < first_figure < first_table
    page = (md.parent / "report.html").read_text()
    assert page.index('<dl class="facts">') < page.index("<h2>Figures</h2>") < page.index("<figure>") \
        < page.index("<table>")
    assert page.count('<dl class="facts">') == 1


def test_headline_shows_the_runs_own_overrides_commit_and_version(real: tuple[Path, Path]) -> None:
    run_dir, md = real
    attrs = read_artifact(run_dir / "run.h5", "alsl.run").attrs
    assert OVERRIDE in attrs["overrides"]
    lines = _headline_md(md.read_text())
    assert _fact(lines, "overrides") == " ".join(f"`{o}`" for o in attrs["overrides"])
    code = _fact(lines, "code")
    assert code.startswith(f"git `{attrs['git_sha']}`") and f"alsl `{attrs['alsl_version']}`" in code
    assert ("(dirty: uncommitted changes)" in code) == attrs["git_dirty"]
    page = (md.parent / "report.html").read_text()
    assert f"<code>{OVERRIDE}</code>" in page and f"<code>{attrs['git_sha']}</code>" in page


def test_headline_reads_the_commit_from_the_run_not_from_here(tmp_path: Path) -> None:
    """A run written at another commit, dirty, by another version: the headline says so (not this checkout's)."""
    sha = "0123456789abcdef0123456789abcdef01234567"
    prov = {"git_sha": sha, "git_dirty": True, "alsl_version": "9.8.7", "overrides": ["seed=41", "cost=tracking"]}
    make_run(tmp_path / "r", n=40, provenance=prov)
    lines = _headline_md(document.render_markdown(_blocks(tmp_path / "r")))
    assert _fact(lines, "overrides") == "`seed=41` `cost=tracking`"
    assert _fact(lines, "code") == f"git `{sha}` (dirty: uncommitted changes) · alsl `9.8.7`"
    make_run(tmp_path / "clean", n=40, provenance={"git_dirty": False, "overrides": []})
    lines = _headline_md(document.render_markdown(_blocks(tmp_path / "clean")))
    assert "dirty" not in _fact(lines, "code") and _fact(lines, "overrides") == "none (the stage's defaults)"


ALERT_DT = '<dt class="alert">'


def test_collisions_are_red_only_when_there_are_some(tmp_path: Path) -> None:
    make_run(tmp_path / "safe", n=40)
    per = {"UAV-1": 9, "UAV-2": 0, "building": 3}
    make_run(tmp_path / "hit", n=40, summary_extra={"collisions": 12, "collisions_per_obstacle": per})
    pages = {k: document.render_html(_blocks(tmp_path / k), k, tmp_path) for k in ("safe", "hit")}
    mds = {k: document.render_markdown(_blocks(tmp_path / k)) for k in ("safe", "hit")}
    assert '<dt class="alert">collisions</dt><dd class="alert">⚠ 12 steps in contact (UAV-1 9, building 3)' \
        in pages["hit"]
    assert "<dt>collisions</dt><dd>0 steps in contact</dd>" in pages["safe"]
    assert ALERT_DT not in pages["safe"] and 'class="alert"' not in pages["safe"].split("</style>")[1]
    assert pages["hit"].count(ALERT_DT) == 1   # the clearances of this run stay positive: only the count is red
    assert re.search(r"\.alert[^{}]*\{[^}]*color:#c00", pages["hit"])   # the class is styled red
    assert _fact(_headline_md(mds["hit"]), "collisions").startswith("**⚠ 12 steps in contact")
    assert _fact(_headline_md(mds["safe"]), "collisions") == "0 steps in contact" and "⚠" not in mds["safe"]


def test_an_unfinished_run_says_so_in_red_at_the_top(tmp_path: Path) -> None:
    make_run(tmp_path / "bad", n=25, status="diverged",
             summary_extra={"diverged": {"t": 1.2, "step": 24, "cause": "the state is not finite (NaN or Inf)"}})
    blocks = _blocks(tmp_path / "bad")
    text = document.render_markdown(blocks)
    assert text.split("\n")[2].startswith("> **status: diverged** — the run did not complete")
    assert _fact(_headline_md(text), "status") == \
        "**⚠ diverged at t = 1.2 s: the state is not finite (NaN or Inf)**"
    page = document.render_html(blocks, "bad", tmp_path)
    assert '<dt class="alert">status</dt><dd class="alert">⚠ diverged at t = 1.2 s' in page


FORGETTING = {
    "tasks": {
        "task01": {"own": 0.02, "final": 0.03, "ratio": 1.5, "online": False},
        "task02": {"own": 0.5, "final": 0.125, "ratio": 0.25, "online": False},
        "online01": {"own": 0.8, "final": 0.8, "ratio": 1.0, "online": True},
    },
    "median_ratio_offline": 0.875,
    "median_ratio_online": 1.0,
}


def test_forgetting_is_one_table_of_own_final_ratio(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=40, summary_extra={"forgetting": FORGETTING})
    text = document.render_markdown(_blocks(tmp_path / "r"))
    assert "forgetting tasks." not in text   # no flattened rows of the summary's keys anywhere
    section = text.split("## Forgetting\n")[1].split("\n## ")[0]
    rows = [line.strip("| ").split(" | ") for line in section.splitlines() if line.startswith("| ")]
    assert rows[0] == ["task", "learned in", "own", "final", "ratio (final / own)"]
    assert [r[0] for r in rows[1:]] == list(FORGETTING["tasks"])   # one row per task, in the summary's order
    for (name, learned, own, final, ratio), task in zip(rows[1:], FORGETTING["tasks"].values(), strict=True):
        assert (float(own), float(final)) == (task["own"], task["final"]), name
        assert ratio == document.fmt(task["final"] / task["own"]), name
        assert learned == ("this run" if task["online"] else "offline bank")
    assert "Median ratio: offline bank tasks 0.875; this run's tasks 1." in section


def _definitions(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("- **") and "**: " in line]


def test_every_term_is_defined_exactly_once(real: tuple[Path, Path]) -> None:
    _, md = real
    text = md.read_text()
    assert text.count("## Terms") == 1 and text.index("## Terms") > text.rindex("\n| ")   # after the tables
    page_text = _page_text((md.parent / "report.html").read_text())
    terms = text.split("## Terms\n")[1]
    assert len(_definitions(terms)) == len(report.TERMS)
    for term, definition in report.TERMS:
        assert terms.count(f"- **{term}**: {definition}") == 1, term
        assert text.count(definition) == 1, term
        assert page_text.count(f"{term}: {definition.replace('`', '')}") == 1, term
    # the comparison's note on lateral offset and side is defined in the terms, not again above the table
    assert rblocks.AVOIDANCE_NOTE not in text


def _titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes if ax.get_visible()]


@pytest.mark.parametrize("n,status", [(13, "complete"), (25, "diverged"), (61, "interrupted")])
def test_snapshot_times_lie_within_the_recorded_run(tmp_path: Path, n: int, status: str) -> None:
    make_run(tmp_path / "r", n=n, status=status)   # 0.6 s, 1.2 s, 3 s at dt = 0.05 s
    run = rdata.load_run(tmp_path / "r")
    t_end = float(run.t[-1])
    times = rfigures.snapshot_times(run)
    assert len(times) == 4 and times[0] == 0.0 and times[-1] == t_end
    assert all(0.0 <= a < b <= t_end for a, b in zip(times, times[1:], strict=False))
    assert all(time in run.t for time in times)   # each a recorded sample
    fig = rfigures._snapshot_figure(run)
    try:
        titles = _titles(fig)
        assert len(titles) == 4 and len(set(titles)) == 4 and not any("asked" in t for t in titles)
        assert all(0.0 <= float(re.fullmatch(r"t = (\S+) s", t)[1]) <= t_end for t in titles), titles
    finally:
        plt.close(fig)


def test_snapshot_times_of_the_papers_horizon_are_its_own(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=401)   # 20 s
    assert np.allclose(rfigures.snapshot_times(rdata.load_run(tmp_path / "r")), (0.0, 7.0, 14.0, 20.0))


def test_snapshot_times_of_the_real_short_run(real: tuple[Path, Path]) -> None:
    run_dir, md = real
    run = rdata.load_run(run_dir)
    assert np.allclose(rfigures.snapshot_times(run), (0.0, 0.2, 0.4, 0.6)) and float(run.t[-1]) == 0.6
    assert (md.parent / rfigures.FIGURES["snapshots"]).is_file()
