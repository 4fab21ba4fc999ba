"""Side by side: this checkout against an earlier commit, measured in one run (`make bench AGAINST=<commit>`).

The earlier commit is exported with `git archive` into a temporary folder (nothing is added to the repository).
Both trees run through their own command line (`[project.scripts] alsl` of their pyproject.toml) in fresh
processes, with this venv's packages, so an API change between them does not matter. Repeats alternate between
the trees, so a change in the shared machine's speed hits both alike. Measured per tree, from the runs'
summary.json `timing`:

- the cold compile: `online-run scenario=uav3 method=alsl` with an empty numba cache (timing.compile_s), and the
  double integrator's and the unicycle's (method=no_memory);
- the warm loop, the compiled step and the selection: the same run again with the cache filled (timing.loop_s,
  step_us_median, selection_s);
- the offline training of one task (wall seconds of `offline-train task=task05`, numba cache filled).

Writes runs/bench/side_by_side.json and docs/BENCHMARKS-side-by-side.md; prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "runs" / "bench"
DOC = REPO / "docs" / "BENCHMARKS-side-by-side.md"
CODE = ("alsl_cli", "benchmarks", "pyproject.toml")   # what "this checkout with uncommitted changes" is about
BASE = ["online-run", "scenario=uav3", "progress=false"]
ONLINE = [*BASE, "method=alsl"]
# (label, timing key or None for a wall time, scale, unit)
# the other vehicles' first runs (no bank of theirs: method=no_memory), cold compile each
PLANTS = {"compile_di_s": "plant=double_integrator", "compile_unicycle_s": "plant=unicycle"}
FIGURES = (("cold compile (s)", "compile_s", 1.0),
           ("cold compile, double integrator no_memory (s)", "compile_di_s", 1.0),
           ("cold compile, unicycle no_memory (s)", "compile_unicycle_s", 1.0), ("warm loop (ms)", "loop_s", 1e3),
           ("compiled step (µs, median)", "step_us_median", 1.0), ("selections (ms, whole run)", "selection_s", 1e3),
           ("offline-train task05 (s)", "offline_s", 1.0))


class Tree:
    """One source tree and how to run its command line."""

    def __init__(self, label: str, root: Path):
        self.label, self.root = label, root
        script = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]["alsl"]
        self.module, self.function = script.split(":")
        self.store = Path(tempfile.mkdtemp(prefix=f"alsl-side-{label}-"))
        self.cache = Path(tempfile.mkdtemp(prefix=f"numba-side-{label}-"))

    def alsl(self, *args: str, cache: Path | None = None) -> float:
        """Run `alsl <args>` of this tree in a fresh process; the wall seconds."""
        code = f"import sys; sys.argv[0] = 'alsl'; from {self.module} import {self.function}; {self.function}()"
        # the kernel's copies and a user plant's modules live under NUMBA_CACHE_DIR (nothing set elsewhere)
        env = {**{k: v for k, v in os.environ.items() if k not in ("ALSL_PLANT_CACHE", "ALSL_KERNEL")},
               "PYTHONPATH": str(self.root), "NUMBA_CACHE_DIR": str(cache or self.cache)}
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", code, *args, f"store.root={self.store}"], cwd=self.root,
                              env=env, capture_output=True, text=True)
        if done.returncode:
            raise SystemExit(f"{self.label}: alsl {' '.join(args)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
        return time.perf_counter() - t0

    def timing(self, run: str) -> dict:
        """The timing part of a run's summary.json."""
        return json.loads((self.store / "online" / run / "summary.json").read_text())["timing"]


def export(ref: str) -> Path:
    """The tree of commit `ref`, exported into a temporary folder."""
    root = Path(tempfile.mkdtemp(prefix="alsl-ref-"))
    archive = subprocess.run(["git", "-C", str(REPO), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    return root


def stats(xs) -> dict:
    """Median, min, max and count."""
    xs = [float(x) for x in xs]
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


def measure(trees: list[Tree], repeats: int) -> dict:
    """Every figure of FIGURES per tree, repeats alternating between the trees."""
    print("training a bank per tree ...", flush=True)
    for tree in trees:
        tree.alsl("offline-train", "-m", "task=glob(task*)", "progress=false")
        tree.alsl("build-task-bank", "progress=false")
        tree.alsl(*ONLINE, "run.name=warmup")   # fills the tree's numba cache
    raw = {tree.label: {key: [] for _, key, _ in FIGURES} for tree in trees}
    for r in range(repeats):
        print(f"repeat {r + 1} of {repeats} ...", flush=True)
        for tree in trees:
            cold = Path(tempfile.mkdtemp(prefix="numba-cold-"))
            tree.alsl(*ONLINE, f"run.name=cold{r}", cache=cold)
            shutil.rmtree(cold, ignore_errors=True)
            for key, plant in PLANTS.items():
                cold = Path(tempfile.mkdtemp(prefix="numba-cold-"))
                tree.alsl(*BASE, "method=no_memory", plant, f"run.name={key}{r}", cache=cold)
                shutil.rmtree(cold, ignore_errors=True)
                raw[tree.label][key].append(tree.timing(f"{key}{r}")["compile_s"])
            tree.alsl(*ONLINE, f"run.name=warm{r}")
            got = raw[tree.label]
            got["compile_s"].append(tree.timing(f"cold{r}")["compile_s"])
            warm = tree.timing(f"warm{r}")
            for key in ("loop_s", "step_us_median", "selection_s"):
                got[key].append(warm[key])
            got["offline_s"].append(tree.alsl("offline-train", "task=task05", "progress=false"))
    return {label: {key: stats(v) for key, v in figures.items()} for label, figures in raw.items()}


def _cell(s: dict, scale: float) -> str:
    return f"{s['median'] * scale:.3g} ({s['min'] * scale:.3g}-{s['max'] * scale:.3g})"


def markdown(res: dict, ref: str, head: str) -> str:
    """The side-by-side table: medians (min-max) and the ratio this checkout / the earlier commit."""
    a, b = res["against"], res["this"]
    lines = ["# Benchmarks side by side", "",
             f"Written by `make bench AGAINST={ref}` (`benchmarks/side_by_side.py`); raw numbers in "
             "`runs/bench/side_by_side.json`. One run, one machine, repeats alternating between the two trees; "
             "medians with (min-max). A ratio above 1 means this checkout takes longer.", "",
             f"- against: `{ref}` ({res['against_sha'][:10]}); this checkout: {head[:10]}"
             f"{' with uncommitted changes to the code' if res['dirty'] else ''}",
             f"- repeats: {res['repeats']}; machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}", "",
             "| figure | against | this checkout | ratio |", "|---|---|---|---|"]
    for label, key, scale in FIGURES:
        x, y = a[key], b[key]
        lines.append(f"| {label} | {_cell(x, scale)} | {_cell(y, scale)} | {y['median'] / x['median']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    """Measure this checkout against an earlier commit and write the side-by-side table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("against", help="the earlier commit (any git revision)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", args.against], check=True, capture_output=True,
                         text=True).stdout.strip()
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    # the code only: `make bench` has just rewritten docs/BENCHMARKS.md
    dirty = bool(subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no", "--",
                                 *CODE], capture_output=True, text=True).stdout.strip())
    ref_root = export(sha)
    trees = [Tree("against", ref_root), Tree("this", REPO)]
    try:
        res = {"against_sha": sha, "head": head, "dirty": dirty, "repeats": args.repeats,
               **measure(trees, args.repeats)}
    finally:
        for tree in trees:
            shutil.rmtree(tree.store, ignore_errors=True)
            shutil.rmtree(tree.cache, ignore_errors=True)
        shutil.rmtree(ref_root, ignore_errors=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "side_by_side.json").write_text(json.dumps(res, indent=2))
    text = markdown(res, args.against, head)
    DOC.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
