"""alsl installs anywhere (issue 12): a wheel carries its Hydra configs (alsl_cli/conf, package data), and an
install of it into a fresh venv runs a stage from a folder outside the checkout; building leaves the checkout as it
was."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from conftest import REPO, assert_ok


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, check=True).stdout


def _sources(dest: Path) -> Path:
    """The checkout's files (tracked and new, not ignored) copied to `dest`: what `make wheel` builds from, so
    setuptools' build/ and egg-info land in the copy, never in the checkout."""
    for name in _git("ls-files", "-z", "-co", "--exclude-standard").split("\0"):
        if name and (REPO / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, dest / name)
    return dest


@pytest.mark.slow
def test_a_wheel_installed_in_a_fresh_venv_runs_outside_the_checkout(tmp_path):
    # what a build in the checkout would leave (other tests may write caches meanwhile: not compared)
    left = ("build", "dist", "alsl_cli.egg-info", "src")
    before = {name: (REPO / name).exists() for name in left}
    src = _sources(tmp_path / "src")
    dist = tmp_path / "dist"
    pip = [sys.executable, "-m", "pip"]
    assert_ok(subprocess.run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)],
                             capture_output=True, text=True))
    (wheel,) = dist.glob("alsl-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    conf = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "alsl_cli" / "conf").rglob("*.yaml"))
    assert conf and set(conf) <= set(names)   # every config ships

    venv = tmp_path / "venv"
    assert_ok(subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], capture_output=True, text=True))
    python = venv / "bin" / "python"
    assert_ok(subprocess.run([*pip, "--python", str(python), "install", "-q", "--no-deps", str(wheel)],
                             capture_output=True, text=True))
    # the dependencies come from the test's own environment (a plain path entry: the editable install of alsl
    # there is a .pth hook, which a path entry does not run, so alsl itself can only come from the wheel)
    purelib = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  capture_output=True, text=True, check=True).stdout.strip())
    (purelib / "alsl_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run([str(python), "-c", "import alsl_cli; print(alsl_cli.__file__)"], cwd=elsewhere,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).is_relative_to(purelib)

    alsl = [str(venv / "bin" / "alsl")]
    ok = assert_ok(subprocess.run([*alsl, "check-config", "online-run", "method=no_memory"], cwd=elsewhere,
                                  capture_output=True, text=True))
    assert ok.stdout.splitlines()[-1] == "check-config online-run: ok"
    helped = assert_ok(subprocess.run([*alsl, "online-run", "--help"], cwd=elsewhere, capture_output=True, text=True))
    assert str(purelib / "alsl_cli" / "conf") in helped.stdout   # the help names the installed configs
    # numpy engine: the compiled one would spend half a minute compiling for the fresh install's own cache
    run = assert_ok(subprocess.run([*alsl, "online-run", "method=no_memory", "scenario.horizon=1.0", "scenario.dt=0.01",
                                    "run.engine=numpy", "progress=false", "store.root=runs"], cwd=elsewhere,
                                   capture_output=True, text=True))
    summary = json.loads((elsewhere / "runs" / "online" / "uav3-no_memory-s0" / "summary.json").read_text())
    assert summary["status"] == "complete" and "run.h5" in run.stdout
    assert sorted(p.name for p in elsewhere.iterdir()) == ["runs"]
    assert {name: (REPO / name).exists() for name in left} == before   # the build left nothing in the checkout
