"""All four stages through the CLI on short horizons into a temporary store.root: artifacts, known answers,
error paths and determinism."""

from __future__ import annotations

import hashlib
import json
import re
import shutil

import h5py
import numpy as np
import pytest
import scipy.linalg
from conftest import SHORT_RUN, TASKS, _workspace, assert_ok, error_line, run_batch

from alsl_cli.pipeline.artifacts import read_artifact

STOP_REASONS = {"threshold", "cap", "converged"}
OBSTACLES = ["uav1", "building", "uav2"]
X0 = [6.5, 3.0]
DT, HORIZON = 0.01, 3.0
N = int(round(HORIZON / DT)) + 1


def numeric(path) -> dict:
    """Every dataset outside provenance/ (numbers and strings) of an HDF5 file."""
    out = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and not name.startswith("provenance"):
            out[name] = obj[()]

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def group_attrs(path) -> dict:
    out = {}

    def visit(name, obj):
        if not name.startswith("provenance"):
            out[name] = {k: np.asarray(v).tolist() for k, v in obj.attrs.items()}

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


@pytest.fixture(scope="module")
def online(trained, tmp_path_factory):
    """Both methods in one -m sweep on (a copy of) the trained store, then a report of the alsl run."""
    store = trained.copy(tmp_path_factory.mktemp("online"))
    # each job writes its job folder: one named by run.name under <store>/online/ is where a single run would be
    assert_ok(store.run("online-run", "-m", "method=alsl,no_memory", *SHORT_RUN, "progress=false",
                        f"hydra.sweep.dir={store.root / 'online'}", "hydra.sweep.subdir=${run.name}"))
    run_dir = store.root / "online" / "uav3-alsl-s0"
    proc = assert_ok(store.run("report", f"run={run_dir}"))
    store.assert_cwd_clean()
    return store, proc


# ------------------------------------------------------------------ offline-train
def test_task_artifacts(trained):
    kinds = {}
    for task in TASKS:
        path = trained.root / "offline" / task / "task.h5"
        with h5py.File(path, "r") as f:
            a = f.attrs
            assert a["alsl_schema"] == "alsl.task" and a["task"] == task
            assert a["stop_reason"] in STOP_REASONS
            kinds[task] = a["kind"]
            names = f["critic/feature_names"].asstr()[()].tolist()
            d = len(names)
            w = f["critic/weights"][()]
            assert w.shape == (d,) and np.all(np.isfinite(w))
            exps = f["critic/exponents"][()]
            assert exps.dtype.kind == "i" and exps.shape == (d, int(a["n"]))
            for name, row in zip(names, exps, strict=True):  # e1^2 -> [2, 0], e1*e2 -> [1, 1], ...
                if name.startswith("e"):
                    powers = [0] * int(a["n"])
                    for var, p in re.findall(r"e(\d+)(?:\^(\d+))?", name):
                        powers[int(var) - 1] += int(p or 1)
                    assert row.tolist() == powers, (name, row)
            samples = f["critic/samples"][()]
            assert samples.shape == (4, d)  # offline.samples=4
            assert f["actor/weights"].shape[0] == d and np.all(np.isfinite(f["actor/weights"][()]))
            res = f["train/residual"][()]
            assert res.ndim == 1 and res.size > 0 and np.all(res >= 0)
            probe = f["probe/states"]
            assert probe.ndim == 2 and probe.shape[0] == 256
            assert "task.horizon=1.0" in json.loads(a["overrides"])
            assert "horizon: 1.0" in f["provenance/config"].asstr()[()]
    assert sorted(kinds.values()).count("dynamic") == 7 and sorted(kinds.values()).count("static") == 3


# ------------------------------------------------------------------ build-task-bank
def test_bank_artifact(trained):
    bank = trained.root / "bank" / "default" / "bank.h5"
    with h5py.File(bank, "r") as f:
        assert f.attrs["alsl_schema"] == "alsl.bank"
        assert [str(t) for t in f.attrs["tasks"]] == list(TASKS)
        inputs = json.loads(f.attrs["inputs"])
        for task in TASKS:
            src = trained.root / "offline" / task / "task.h5"
            with h5py.File(src, "r") as t:
                samples, probe, kind = t["critic/samples"][()], t["probe/states"][()], t.attrs["kind"]
                exps = t["critic/exponents"][()]
            d = samples.shape[1]
            g = f[f"tasks/{task}"]
            assert g.attrs["kind"] == kind
            mean, cov, fisher = g["mean"][()], g["cov"][()], g["fisher"][()]
            assert mean.shape == (d,) and cov.shape == (d, d) and fisher.shape == (d,)
            np.testing.assert_allclose(mean, samples.mean(axis=0), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(cov, cov.T, atol=1e-12)
            assert np.linalg.eigvalsh(cov).min() >= -1e-12
            assert np.all(fisher >= 0)
            np.testing.assert_array_equal(g["probe_states"][()], probe)
            np.testing.assert_array_equal(f["exponents"][()], exps)
            assert str(src.resolve()) in inputs
        kinds = [f[f"tasks/{t}"].attrs["kind"] for t in TASKS]
        assert kinds.count("dynamic") == 7 and kinds.count("static") == 3


# ------------------------------------------------------------------ online-run
@pytest.mark.parametrize("method", ["alsl", "no_memory"])
def test_online_run_artifacts(online, method):
    store, _ = online
    run_dir = store.root / "online" / f"uav3-{method}-s0"
    data = numeric(run_dir / "run.h5")
    t, x, x_d, e, u = (data[k] for k in ("t", "x", "x_d", "e", "u"))
    assert t.shape == (N,) and t[0] == 0.0 and t[-1] == pytest.approx(HORIZON)
    np.testing.assert_allclose(np.diff(t), DT, atol=1e-9)
    assert x.shape == x_d.shape == e.shape == u.shape == (N, 2)
    np.testing.assert_array_equal(e, x - x_d)
    np.testing.assert_allclose(x[0], X0)
    assert data["e_hjb"].shape == (N,)
    assert data["barrier"].shape == data["clearance"].shape == (N, len(OBSTACLES))
    with h5py.File(run_dir / "run.h5", "r") as f:
        feature_names = f.attrs["feature_names"]
        assert [str(n) for n in f.attrs["obstacle_names"]] == OBSTACLES
        assert f.attrs["method"] == method and f.attrs["status"] == "complete"
        segments = sorted(f["tasks"])
        seg_attrs = [dict(f[f"tasks/{s}"].attrs) for s in segments]
        inputs = json.loads(f.attrs["inputs"])
    K = data["critic_t"].shape[0]
    assert data["critic_weights"].shape == (K, len(feature_names)) and K >= 2
    assert np.all(np.diff(data["critic_t"]) > 0)
    for name in OBSTACLES:
        assert data[f"obstacles/{name}/position"].shape == (N, 2)
    np.testing.assert_allclose(data["obstacles/uav1/position"][0], [10.0, 3.0])  # Eq. 30 at t = 0
    np.testing.assert_allclose(data["obstacles/building/position"], np.tile([11.5, 9.5], (N, 1)))
    assert segments and segments[0] == "01"
    assert seg_attrs[0]["obstacle"] == "uav1" and seg_attrs[0]["start"] == 0.0

    s = json.loads((run_dir / "summary.json").read_text())
    assert (s["status"], s["scenario"], s["method"], s["seed"]) == ("complete", "uav3", method, 0)
    assert s["collisions"] == int(np.any(data["clearance"] < 0, axis=1).sum())
    assert list(s["min_clearance"]) == OBSTACLES
    for q, name in enumerate(OBSTACLES):
        assert s["min_clearance"][name] == pytest.approx(data["clearance"][:, q].min(), rel=1e-12)
    assert s["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum(e * e, axis=1))), rel=1e-12)
    assert s["max_error"] == pytest.approx(np.linalg.norm(e, axis=1).max(), rel=1e-12)
    assert s["control_effort"] == pytest.approx(np.sum(u * u) * DT, rel=1e-12)
    assert len(s["tasks"]) == len(segments)
    for task, attrs in zip(s["tasks"], seg_attrs, strict=True):
        for key in ("obstacle", "kind", "start", "end", "rmse", "hjb_median", "hjb_converge_time",
                    "selected", "selection_cost"):
            assert key in task
        assert task["obstacle"] == attrs["obstacle"] and task["start"] == pytest.approx(attrs["start"])
        assert task["end"] == pytest.approx(attrs["end"]) and task["kind"] in ("dynamic", "static")
        assert task["hjb_converge_time"] is None or 0 <= task["hjb_converge_time"] <= HORIZON
    first = s["tasks"][0]
    if method == "alsl":
        assert s["bank"] == "default"
        assert len(first["selected"]) == 2 == len(first["selection_cost"])  # method.m_sel = 2
        assert set(first["selected"]) <= set(TASKS)
    bank = store.root / "bank" / "default" / "bank.h5"
    # every method's forgetting is measured on the bank, so it is an input of every run, hashed as it was read
    assert inputs == {str(bank.resolve()): hashlib.sha256(bank.read_bytes()).hexdigest()}
    if method != "alsl":
        assert s["bank"] is None
        assert all(task["selected"] == [] for task in s["tasks"])
    tm = s["timing"]
    for key in ("wall_s", "step_us_median", "step_us_p99", "realtime_factor"):
        assert tm[key] > 0
    assert tm["step_us_p99"] >= tm["step_us_median"]


def test_selection_picks_the_cheapest_candidates(online):
    store, _ = online
    with h5py.File(store.root / "online" / "uav3-alsl-s0" / "run.h5", "r") as f:
        for seg in f["tasks"]:
            g = f[f"tasks/{seg}"]
            if not len(g.attrs["selected"]):
                continue
            cand = g["candidates"].asstr()[()].tolist()
            cost = g["cost"][()]
            picked = [str(c) for c in g.attrs["selected"]]
            np.testing.assert_allclose(g.attrs["selection_cost"], [cost[cand.index(p)] for p in picked])
            assert picked == [cand[i] for i in np.argsort(cost, kind="stable")[: len(picked)]]


def test_methods_differ(online):
    store, _ = online
    a = numeric(store.root / "online" / "uav3-alsl-s0" / "run.h5")
    b = numeric(store.root / "online" / "uav3-no_memory-s0" / "run.h5")
    np.testing.assert_array_equal(a["x_d"], b["x_d"])  # same scenario
    assert not np.array_equal(a["critic_weights"], b["critic_weights"])  # consolidation acted


# ------------------------------------------------------------------ report
def test_report(online):
    store, proc = online
    out = store.root / "reports" / "online-uav3-alsl-s0"   # a sweep job: its sweep folder (online/) in front
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert {"fig1_snapshots.png", "fig2_tracking_error.png", "fig3_hjb_error.png", "timeline.png",
            "clearance.png"} <= set(pngs)
    for name in pngs:
        raw = (out / name).read_bytes()
        assert raw[:8] == b"\x89PNG\r\n\x1a\n" and len(raw) > 2000
    md = (out / "report.md").read_text()
    assert "uav3-alsl-s0" in md
    for name in pngs:
        assert name in md
    assert f"report: wrote {out / 'report.md'}" in proc.stdout


# ------------------------------------------------------------------ known answers
def test_known_answer_vl2010(ws):
    assert_ok(ws.run("offline-train", "task=vl2010", "offline.method=gauss_newton", "critic.init=given",
                     "critic.init_weights=[1,1,1]", "progress=false"))
    path = ws.root / "offline" / "vl2010" / "task.h5"
    with h5py.File(path, "r") as f:
        assert f.attrs["stop_reason"] in STOP_REASONS
        assert f["critic/feature_names"].asstr()[()].tolist() == ["e1^2", "e1*e2", "e2^2"]
        np.testing.assert_allclose(f["critic/init"][()], [1.0, 1.0, 1.0])
        np.testing.assert_allclose(f["critic/weights"][()], [0.5, 0.0, 1.0], atol=1e-4)
    written = sorted(str(p.relative_to(ws.root)) for p in ws.root.rglob("*") if p.is_file())
    # the task folder holds the artifact and its lock; Hydra's log of the run is under logs/ (no .hydra/ there)
    assert written == ["logs/offline/vl2010/offline_train.log", "offline/vl2010/.alsl.lock",
                       "offline/vl2010/task.h5"], written


LQR_CASES = {
    # unstable (eigenvalues 1 and -2), one input
    "2 states, 1 input": (np.array([[0.0, 1.0], [2.0, -1.0]]), np.array([[0.0], [1.0]]),
                          np.array([[2.0, 0.5], [0.5, 1.0]]), np.array([[0.5]])),
    # unstable (eigenvalues 1, -1 +- i), two inputs, Q and R not diagonal (issue 14, item 6)
    "3 states, 2 inputs": (np.array([[1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, -1.0, -1.0]]),
                           np.array([[1.0, 0.0], [0.0, 0.0], [0.5, 1.0]]),
                           np.array([[3.0, 0.5, 0.0], [0.5, 2.0, 0.2], [0.0, 0.2, 1.0]]),
                           np.array([[1.0, 0.2], [0.2, 0.5]])),
}


@pytest.mark.parametrize("case", LQR_CASES)
def test_known_answer_lqr(ws, case):
    """task=lqr from critic.init=zeros reaches the Riccati solution: W = the entries of e^T P e (cross terms
    doubled), P from scipy.linalg.solve_continuous_are, to 1e-6."""
    A, B, Q, R = LQR_CASES[case]
    assert np.linalg.eigvals(A).real.max() > 0
    mat = lambda m: "[" + ",".join("[" + ",".join(repr(float(v)) for v in row) + "]" for row in m) + "]"  # noqa: E731
    assert_ok(ws.run("offline-train", "task=lqr", "critic.init=zeros", f"plant.A={mat(A)}", f"plant.B={mat(B)}",
                     f"cost.Q={mat(Q)}", f"cost.R={mat(R)}", "progress=false"))
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    with h5py.File(ws.root / "offline" / "lqr" / "task.h5", "r") as f:
        assert f.attrs["plant"] == "linear"
        exponents = f["critic/exponents"][()]
        np.testing.assert_array_equal(f["critic/init"][()], np.zeros(len(exponents)))
        w = f["critic/weights"][()]
    pairs = [np.flatnonzero(row).tolist() * (2 if row.max() == 2 else 1) for row in exponents]
    expected = [P[i, j] * (1 if i == j else 2) for i, j in pairs]
    assert len(expected) == len(A) * (len(A) + 1) // 2
    np.testing.assert_allclose(w, expected, rtol=1e-6)


# ------------------------------------------------------------------ error paths
@pytest.fixture(scope="module")
def broken(trained, tmp_path_factory):
    """The failing pipeline calls, side by side, each in its own workspace."""

    # (damaged, foreign and mismatched artifacts: tests/test_faults.py)
    cases = {
        "missing_task": ["build-task-bank", "bank.tasks=[task01,task04]"],
        "missing_bank": ["online-run", *SHORT_RUN],
        "missing_run": ["report", "run=/nonexistent/online/nothing"],
    }
    results = run_batch(tmp_path_factory.mktemp("broken"), cases)
    for space, _ in results.values():
        space.assert_cwd_clean()
        assert not list(space.root.rglob("run.h5")) and not list(space.root.rglob("task.h5"))
    return results


def test_missing_task_artifact(broken):
    space, proc = broken["missing_task"]
    line = error_line(proc, "build-task-bank", code=3)
    assert str(space.root / "offline" / "task01" / "task.h5") in line
    assert "alsl offline-train task=task01" in line
    assert not (space.root / "bank" / "default" / "bank.h5").exists()


def test_online_run_missing_bank(broken):
    space, proc = broken["missing_bank"]
    line = error_line(proc, "online-run", code=3)
    assert str(space.root / "bank" / "default" / "bank.h5") in line
    assert "alsl build-task-bank" in line


def test_report_of_missing_run(broken):
    error_line(broken["missing_run"][1], "report", "/nonexistent/online/nothing", "does not exist", code=3)


# ------------------------------------------------------------------ determinism
def test_same_config_and_seed_give_identical_runs(online, tmp_path):
    store, _ = online
    first = store.root / "online" / "uav3-alsl-s0"
    again = _workspace(tmp_path / "again")
    (again.root / "bank" / "default").mkdir(parents=True)
    shutil.copy(store.root / "bank" / "default" / "bank.h5", again.root / "bank" / "default" / "bank.h5")
    assert_ok(again.run("online-run", "method=alsl", *SHORT_RUN, "progress=false"))  # single run vs the sweep
    again.assert_cwd_clean()
    second = again.root / "online" / "uav3-alsl-s0"
    a, b = numeric(first / "run.h5"), numeric(second / "run.h5")
    assert sorted(a) == sorted(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    ga, gb = group_attrs(first / "run.h5"), group_attrs(second / "run.h5")
    assert ga == gb
    provenance = {"alsl_version", "git_sha", "git_dirty", "created_utc", "packages", "overrides", "inputs"}
    with h5py.File(first / "run.h5", "r") as fa, h5py.File(second / "run.h5", "r") as fb:
        ra = {k: np.asarray(v).tolist() for k, v in fa.attrs.items() if k not in provenance}
        rb = {k: np.asarray(v).tolist() for k, v in fb.attrs.items() if k not in provenance}
    assert ra == rb and ra["seed"] == 0
    sa = json.loads((first / "summary.json").read_text())
    sb = json.loads((second / "summary.json").read_text())
    sa.pop("timing"), sb.pop("timing")
    sa.pop("run_sha256"), sb.pop("run_sha256")   # the digest of the whole file, whose provenance holds the time
    for s in (sa, sb):   # what the command line said and where the run is stored, not what it computed
        s.pop("overrides"), s["config"].pop("store")
    for s in (sa, sb):  # the per-task selection wall time is timing too
        for task in s["tasks"]:
            task.pop("selection_time_s", None)
    assert sa == sb


def test_bank_frozen_weight_test(trained):
    """build-task-bank writes the frozen-weight test beside the bank: per encounter task, the mean episode costs
    of the init frozen, the bank mean frozen and learning from the init, and the bank mean's relative cost."""
    summary = json.loads((trained.root / "bank" / "default" / "summary.json").read_text())
    rows = summary["frozen_test"]["tasks"]
    assert sorted(rows) == [f"task{i:02d}" for i in range(1, 11)]
    for r in rows.values():
        assert r["init"] > 0 and r["bank_mean"] > 0 and r["learning"] > 0
        assert r["mean_vs_init"] == pytest.approx(r["bank_mean"] / r["init"] - 1.0)
    art = read_artifact(trained.root / "bank" / "default" / "bank.h5", "alsl.bank")
    assert art["tasks/task01/frozen/init"].shape == (8,)
    assert np.mean(art["tasks/task01/frozen/init"]) == pytest.approx(rows["task01"]["init"])
