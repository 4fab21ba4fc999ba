"""Tests of alsl_cli.reports.sweep: grouping a sweep's jobs by their differing overrides, listing the jobs without a
complete run, the plots, and `alsl report sweep=`."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402
from conftest import _workspace, assert_ok, error_line, in_stage  # noqa: E402
from test_report import assert_self_contained, make_run  # noqa: E402

from alsl_cli.model.stats import bootstrap_ci  # noqa: E402
from alsl_cli.pipeline import jobs  # noqa: E402
from alsl_cli.pipeline.artifacts import JOB_MARKER  # noqa: E402
from alsl_cli.pipeline.errors import ArtifactError  # noqa: E402
from alsl_cli.pipeline.summary import RunSummary  # noqa: E402
from alsl_cli.reports import runs as rruns  # noqa: E402
from alsl_cli.reports import sweep  # noqa: E402
from alsl_cli.reports import table as rtable  # noqa: E402


def _job(folder: Path, name: str, overrides: list[str]) -> Path:
    """A Hydra multirun job folder of online-run (as Hydra leaves it); its run, if any, goes into it."""
    hydra_dir = folder / name / ".hydra"
    hydra_dir.mkdir(parents=True)
    config = {"seed": 0, "scenario": {"name": "two_uavs_building"}, "method": {"name": "alsl"}, "run": {"name": name}}
    (hydra_dir / "config.yaml").write_text(yaml.safe_dump(config))
    (hydra_dir / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    return hydra_dir.parent


def _config(seed: int, **keys) -> dict:
    """A run's resolved config as its summary records it: `keys` given as section__key=value."""
    config: dict = {"seed": seed, "scenario": {"horizon": 1.0}}
    for dotted, value in keys.items():
        section, key = dotted.split("__")
        config.setdefault(section, {})[key] = value
    return config


def _lam_job(folder: Path, lam: str, seed: int, **run) -> Path:
    """A job of `method.lam=<lam> seed=<seed>` and, unless run is None, its run in its folder (make_run
    keywords)."""
    job = _job(folder, f"lam{lam}-s{seed}", ["method=alsl", f"method.lam={lam}", f"seed={seed}", "scenario.horizon=1.0"])
    if run.pop("run", True):
        extra = {"config": _config(seed, method__lam=float(lam)), **run.pop("summary_extra", {})}
        make_run(job, n=40, seed=seed, summary_extra=extra, **run)
    return job


def _failed(job: Path, error: str) -> None:
    (job / JOB_MARKER).write_text(json.dumps({"command": "online-run", "status": "failed", "error": error}))


RMSE = {("0.01", 0): 1.0, ("0.01", 1): 2.0, ("0.1", 0): 3.0, ("0.1", 1): 5.0}


@pytest.fixture(scope="module")
def lam_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two λ values x two seeds, every run complete; and the sweep report of it."""
    base = tmp_path_factory.mktemp("lam")
    folder = base / "multi"
    for (lam, seed), rmse in RMSE.items():
        extra = {"rmse": rmse, "selection_relevance": 0.5 + 0.1 * seed, "selection_outcome": 0.4 + 0.2 * seed,
                 "feedback_effort": rmse / 2, "hjb_improvement": 0.9 + 0.3 * seed}
        _lam_job(folder, lam, seed, summary_extra=extra)
    return folder, sweep.write_sweep(folder, base / "out")


# ------------------------------------------------------------------ grouping


def test_rows_split_by_the_overrides_that_differ(lam_sweep) -> None:
    folder, md = lam_sweep
    found = sweep.collect_sweep(folder)
    assert found.group_keys == ("method.lam",) and found.issues == ()
    assert found.fixed == ("method=alsl", "scenario.horizon=1.0")
    lines = list(csv.DictReader((md.parent / "sweep.csv").open()))
    assert list(lines[0])[:7] == ["scenario", "method", "method.lam", "status", "n", "seeds", "runs"]
    assert [(x["method.lam"], x["status"], x["n"], x["seeds"]) for x in lines] == [
        ("0.01", "complete", "2", "0, 1"),
        ("0.1", "complete", "2", "0, 1"),
    ]
    for line in lines:
        values = [RMSE[line["method.lam"], s] for s in (0, 1)]
        mean, lo, hi = bootstrap_ci(values)
        assert float(line["rmse"]) == mean == sum(values) / 2
        assert (float(line["rmse_lo"]), float(line["rmse_hi"])) == (lo, hi)
    text = md.read_text()
    assert text.startswith("# Sweep: multi\n")
    assert (
        "- jobs: 4 (4 complete)" in text
        and "group keys (config keys that differ between runs of one scenario and method): `method.lam`" in text
    )
    assert "| method | method.lam | status | n | seeds | collisions [steps] |" in text
    mean, lo, hi = bootstrap_ci([3.0, 5.0])
    assert (
        "| alsl | 0.1 | complete | 2 | 0, 1 | 0 [0, 0] |" in text
        and f"{mean:.4g} [{lo:.4g}, {hi:.4g}]" in text
    )
    assert "Every job has a complete run" in text


def test_several_swept_keys_each_split_and_sort_by_value(tmp_path: Path) -> None:
    for m_sel in ("2", "10"):
        for w_ac in ("0.2", "0.4"):
            for seed in (0, 1):
                name = f"m{m_sel}-ac{w_ac}-s{seed}"
                overrides = [
                    "sweep=selection",
                    f"method.m_sel={m_sel}",
                    f"selection.w_ac={w_ac}",
                    f"seed={seed}",
                ]
                job = _job(tmp_path / "multi", name, overrides)
                config = _config(seed, method__m_sel=int(m_sel), selection__w_ac=float(w_ac))
                make_run(job, n=40, seed=seed, summary_extra={"config": config})
    found = sweep.collect_sweep(tmp_path / "multi")
    assert found.group_keys == ("method.m_sel", "selection.w_ac") and found.fixed == ("sweep=selection",)
    table = rtable.comparison_table(list(found.entries), n_boot=100, group_keys=found.group_keys)
    assert [(r.group, len(r.runs)) for r in table.rows] == [
        (("2", "0.2"), 2),
        (("2", "0.4"), 2),
        (("10", "0.2"), 2),
        (("10", "0.4"), 2),
    ]
    assert table.paired == ()  # one method has a row per group: no single baseline row to pair against


def test_a_seed_only_sweep_has_no_group_keys(tmp_path: Path) -> None:
    for seed in (0, 1):
        job = _job(tmp_path / "multi", f"s{seed}", ["method=alsl", f"seed={seed}"])
        make_run(job, n=40, seed=seed, summary_extra={"config": _config(seed)})
    found = sweep.collect_sweep(tmp_path / "multi")
    assert found.group_keys == () and found.fixed == ("method=alsl",) and len(found.entries) == 2


# ------------------------------------------------------------------ jobs without a complete run


def test_failed_unfinished_and_diverged_jobs_are_listed(tmp_path: Path) -> None:
    folder = tmp_path / "multi"
    _lam_job(folder, "0.01", 0)
    _lam_job(folder, "0.01", 1)
    _failed(_lam_job(folder, "1", 0, run=False), "bank default not found")
    _lam_job(folder, "1", 1, run=False)  # neither summary nor marker: running or broken
    _lam_job(folder, "0.1", 0, status="diverged")
    # A summary left by an earlier sweep into the same folder, older than the job: not this job's.
    stale = _lam_job(folder, "0.1", 1)
    past = os.stat(stale / ".hydra" / "config.yaml").st_mtime - 60
    os.utime(stale / "summary.json", (past, past))
    # A failure marker older than the job (an earlier failed run into the same folder) is ignored.
    _failed(folder / "lam0.01-s1", "old")
    os.utime(folder / "lam0.01-s1" / JOB_MARKER, (past, past))

    found = sweep.collect_sweep(folder)
    issues = {i.job: i for i in found.issues}
    assert sorted(issues) == ["lam0.1-s0", "lam0.1-s1", "lam1-s0", "lam1-s1"]
    assert (issues["lam1-s0"].state, issues["lam1-s0"].reason) == (
        "failed",
        "online-run: bank default not found",
    )
    assert issues["lam1-s0"].overrides == "method.lam=1 seed=0"
    assert issues["lam1-s1"].state == "running or broken" and "no summary yet" in issues["lam1-s1"].reason
    assert (
        issues["lam0.1-s1"].state == "running or broken" and "predates the job" in issues["lam0.1-s1"].reason
    )
    assert issues["lam0.1-s0"].state == "diverged"
    assert sorted((e.path.name, e.status) for e in found.entries) == [
        ("lam0.01-s0", "complete"),
        ("lam0.01-s1", "complete"),
        ("lam0.1-s0", "diverged"),
    ]

    text = sweep.write_sweep(folder, tmp_path / "out").read_text()
    assert "- jobs: 6 (2 complete, 1 diverged, 1 failed, 2 running or broken)" in text
    assert "> **Jobs without a complete run: 1 diverged, 1 failed, 2 running or broken**" in text
    listed = text.split(f"## {sweep._ISSUES_HEADING}\n")[1].split("\n## ")[0]
    assert "| lam1-s0 | method.lam=1 seed=0 | failed | online-run: bank default not found |" in listed
    assert "| lam1-s1 | method.lam=1 seed=1 | running or broken | no summary yet (" in listed
    assert "| lam0.1-s0 | method.lam=0.1 seed=0 | diverged | its run stopped with status diverged" in listed
    assert "| alsl | 0.1 | diverged | 1 | 0 |" in text and "| alsl | 0.01 | complete | 2 | 0, 1 |" in text
    assert ("No run holds a value of: feedback effort, HJB improvement over the start, selection outcome, "
            "selection kind match (no figure).") in text


def test_missing_jobs_are_listed(tmp_path: Path) -> None:
    folder = tmp_path / "multi"
    for seed in (0, 1):
        _job(folder, f"{seed}", ["method=alsl", f"method.lam=0.{seed + 1}", f"seed={seed}"])
    meta = {
        "hydra": {
            "sweeper": {"params": {"method.lam": "0.1,0.2,0.3", "seed": "range(0,2)"}},
            "overrides": {"task": ["method=alsl", "method.lam=0.1,0.2"]},  # the command line's wins
        }
    }
    (folder / "multirun.yaml").write_text(yaml.safe_dump(meta))
    assert jobs.expected_jobs(folder) == 4
    found = sweep.collect_sweep(folder)
    assert found.entries == ()
    states = [(i.job, i.state) for i in found.issues]
    assert states == [("0", "running or broken"), ("1", "running or broken"), (".", "missing jobs")]
    assert "sweeps 4 jobs but 2 job folders are here" in found.issues[2].reason


def test_a_folder_without_online_jobs_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="does not exist"):
        sweep.collect_sweep(tmp_path / "nothing")
    with pytest.raises(ArtifactError, match="no online-run job found"):
        sweep.write_sweep(tmp_path, tmp_path / "out")


# ------------------------------------------------------------------ figures and html


def test_plots_exist_and_are_embedded_in_the_html(lam_sweep) -> None:
    _, md = lam_sweep
    assert plt.get_fignums() == []
    text = md.read_text()
    for _, label, file in sweep.SWEEP_METRICS:
        image = mpimg.imread(md.parent / file)
        assert image.shape[0] > 200 and image[..., :3].std() > 0.01, file
        assert f"![{label}]({file})" in text
    assert_self_contained((md.parent / "report.html").read_text(), len(sweep.SWEEP_METRICS))


def test_a_metric_plot_has_a_box_and_a_point_per_run() -> None:
    entries = [
        rruns.RunEntry(
            Path(f"/r/{lam}-{s}"), RunSummary(status=st, method="alsl", seed=s, rmse=v), (lam,)
        )
        for lam, s, st, v in (
            ("0.1", 0, "complete", 1.0),
            ("0.1", 1, "complete", 2.0),
            ("0.1", 2, "diverged", 9.0),
        )
    ]
    table = rtable.comparison_table(entries, n_boot=100, group_keys=("method.lam",))
    fig = sweep._metric_figure(table, "rmse", "RMSE [m]")
    try:
        (ax,) = fig.axes
        runs, partial = [line for line in ax.lines if line.get_label() in ("run", "run not complete")]
        assert sorted(runs.get_ydata()) == [1.0, 2.0] and list(partial.get_ydata()) == [9.0]
        assert max(abs(x) for x in [*runs.get_xdata(), *partial.get_xdata()]) <= 0.15  # one group, jittered
        assert [t.get_text() for t in ax.get_xticklabels()] == ["alsl\nmethod.lam=0.1"]
    finally:
        plt.close(fig)


def test_min_clearance_is_the_minimum_over_obstacles() -> None:
    entry = rruns.RunEntry(Path("/r"), RunSummary(min_clearance={"a": 0.5, "b": -0.25, "c": None}))
    assert sweep._run_value(entry, sweep.MIN_CLEARANCE) == -0.25


# ------------------------------------------------------------------ the command


def test_report_takes_exactly_one_of_run_compare_sweep(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    cases = {
        "two": ["report", "sweep=somewhere", "run=elsewhere"],
        "three": ["report", "run=a", "compare=b", "sweep=c"],
        "baseline": ["report", "sweep=somewhere", "baseline=reset"],
        "no_jobs": ["report", f"sweep={tmp_path / 'empty'}"],
    }
    results = in_stage(tmp_path / "cli", cases)
    error_line(
        results["two"][1], "report", "takes one of run=", "not both", "run=elsewhere and sweep=somewhere"
    )
    error_line(results["three"][1], "report", "not all three", "run=a and compare=b and sweep=c")
    error_line(results["baseline"][1], "report", "baseline=reset", "compare=")
    error_line(results["no_jobs"][1], "report", "no online-run job found", code=3)   # no artifacts there


@pytest.mark.slow
def test_report_sweep_of_a_real_sweep(tmp_path: Path) -> None:
    """Two λ values x two seeds of no_memory (no bank needed) and a λ the config refuses (its jobs fail and
    leave their error marker), then `alsl report sweep=`."""
    w = _workspace(tmp_path)
    multi = tmp_path / "multi"
    sweep_args = ["method=no_memory", "method.lam=0.0,0.1,-1", "seed=0,1", "scenario.horizon=1.0"]
    proc = w.run("online-run", "-m", *sweep_args, "scenario.dt=0.01", f"hydra.sweep.dir={multi}", "progress=false")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.splitlines()[-1] == (f"alsl online-run: error: 2 of 6 jobs failed: see {multi}; alsl report "
                                            f"sweep={multi} lists them (allow_failed_jobs=true exits 0)")
    proc = assert_ok(w.run("report", f"sweep={multi}"))
    w.assert_cwd_clean()
    out = w.root / "reports" / "sweep-multi"
    assert f"report: wrote {out / 'sweep.md'}" in proc.stdout
    lines = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(x["method"], x["method.lam"], x["n"], x["seeds"]) for x in lines] == [
        ("no_memory", "0.0", "2", "0, 1"),
        ("no_memory", "0.1", "2", "0, 1"),
    ]
    by_lam: dict[float, list[dict]] = {}
    for summary in sorted(multi.glob("*/summary.json")):   # each job's run is in its own job folder
        data = json.loads(summary.read_text())
        by_lam.setdefault(data["config"]["method"]["lam"], []).append(data)
    assert sorted(by_lam) == [0.0, 0.1]
    for line in lines:
        summaries = by_lam[float(line["method.lam"])]
        assert len(summaries) == 2
        for key in ("rmse", "control_effort"):
            assert float(line[key]) == pytest.approx(sum(s[key] for s in summaries) / 2, rel=1e-12)
    text = (out / "sweep.md").read_text()
    for seed in (0, 1):
        row = (
            f"| {4 + seed:03d}-uav3-no_memory-s{seed} | method.lam=-1 seed={seed} | failed | online-run: invalid "
            "config: method.lam=-1"
        )
        assert row in text
    figures = sorted(out.glob("sweep_*.png"))
    assert len(figures) >= 5
    assert_self_contained((out / "report.html").read_text(), len(figures))
