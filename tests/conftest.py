"""Shared fixtures of the CLI, config and pipeline tests.

Every CLI call runs the installed console script `alsl` as a subprocess (so Hydra parses a real argv) in an
empty working folder, with `store.root=<tmp>` so nothing lands in the repository's `runs/`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (a red CI is reproducible); HYPOTHESIS_PROFILE=explore
# draws new ones, 10x as many, to look for more.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, max_examples=300)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]


@contextmanager
def edited(path):
    """Open an artifact with h5py to change it, then reseal it, as a repair tool would (an unsealed edit reads as
    damage): the readers' own checks then see the change."""
    import h5py

    from alsl_cli.artifacts import seal

    with h5py.File(path, "r+") as f:
        yield f
    seal(path)

CONF = REPO / "alsl_cli" / "conf"
ALSL = Path(sys.executable).parent / "alsl"
STAGES = ("offline-train", "build-task-bank", "online-run", "report")

# Short settings: offline tasks of 1 s, online runs of 3 s (the uav3 reference ends at 20 s).
SHORT_TASK = ("task.horizon=1.0", "task.dt=0.01", "offline.samples=4")
SHORT_RUN = ("scenario.horizon=3.0", "scenario.dt=0.01")
TASKS = tuple(f"task{i:02d}" for i in range(1, 11))


def _env(debug: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("ALSL_DEBUG", "HYDRA_FULL_ERROR")}
    env["COLUMNS"] = "200"  # rich tables and typer help wide enough to read in one piece
    if debug:
        env["ALSL_DEBUG"] = "1"
    return env


def alsl(args, cwd: Path, debug: bool = False, timeout: float = 240) -> subprocess.CompletedProcess:
    """Run `alsl *args` in `cwd`; text output captured."""
    assert ALSL.exists(), f"console script {ALSL} missing: pip install -e ."
    return subprocess.run([str(ALSL), *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          env=_env(debug), timeout=timeout, check=False)


def assert_ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc


def error_line(proc: subprocess.CompletedProcess, command: str, *needles: str, code: int | None = 2) -> str:
    """The process failed (with `code`, or any non-zero code if None) printing exactly one stderr line
    `alsl <command>: error: ...` that contains every needle, and no traceback anywhere."""
    if code is None:
        assert proc.returncode != 0, proc.stdout
    else:
        assert proc.returncode == code, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{proc.stderr}"
    line = lines[0]
    assert line.startswith(f"alsl {command}: error: "), line
    assert "Traceback" not in proc.stderr + proc.stdout
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    return line


@dataclass
class Workspace:
    """An empty working folder (`cwd`) and a store root (`root`) beside it."""

    cwd: Path
    root: Path
    calls: list = field(default_factory=list)

    def run(self, *args, debug: bool = False, root: bool = True) -> subprocess.CompletedProcess:
        """`alsl *args` in cwd; stage commands and check-config get `store.root=<root>` appended."""
        args = [str(a) for a in args]
        if root and args and args[0] in (*STAGES, "check-config"):
            args.append(f"store.root={self.root}")
        self.calls.append(args)
        return alsl(args, self.cwd, debug=debug)

    def assert_cwd_clean(self):
        left = sorted(p.name for p in self.cwd.iterdir())
        assert left == [], f"alsl wrote {left} into its working folder (calls: {self.calls})"


def in_process(base: Path, cases: dict[str, list]) -> dict[str, tuple[Workspace, subprocess.CompletedProcess]]:
    """Like run_batch, but each call through the CLI's typer app in this process (typer's CliRunner): for calls
    the preflight refuses before Hydra runs (a bad config), the same code path as the console script, without
    the second or so a subprocess takes to start."""
    from typer.testing import CliRunner

    from alsl_cli.cli import app

    out = {}
    for key, args in cases.items():
        space = _workspace(base / key)
        argv = [str(a) for a in args] + [f"store.root={space.root}"]
        cwd = os.getcwd()
        os.chdir(space.cwd)
        try:
            result = CliRunner().invoke(app, argv)
        finally:
            os.chdir(cwd)
        out[key] = (space, subprocess.CompletedProcess(argv, result.exit_code, result.stdout, result.stderr))
    return out


def _workspace(base: Path) -> Workspace:
    cwd, root = base / "cwd", base / "store"
    cwd.mkdir(parents=True)
    return Workspace(cwd, root)


def run_batch(base: Path, cases: dict[str, list], prepare=None) -> dict[str, tuple[Workspace, subprocess.CompletedProcess]]:
    """Run independent `alsl` calls side by side, each in its own workspace under `base` (saves wall time).

    `prepare` maps a case to a function that sets up its workspace (e.g. copies an artifact) first.
    """
    spaces = {key: _workspace(base / key) for key in cases}
    for key, fn in (prepare or {}).items():
        fn(spaces[key])
    with ThreadPoolExecutor(max_workers=max(2, (os.cpu_count() or 2) + 1)) as pool:
        futures = {key: pool.submit(spaces[key].run, *args) for key, args in cases.items()}
        return {key: (spaces[key], fut.result()) for key, fut in futures.items()}


@pytest.fixture
def ws(tmp_path):
    """A fresh workspace; fails the test if anything was written to the working folder."""
    w = _workspace(tmp_path)
    yield w
    w.assert_cwd_clean()


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """A store with all ten offline tasks trained short (one -m glob sweep) and the default bank built.

    Read-only for tests: copy a file before changing it.
    """
    w = _workspace(tmp_path_factory.mktemp("trained"))
    assert_ok(w.run("offline-train", "-m", "task=glob(task*)", *SHORT_TASK, "progress=false"))
    assert_ok(w.run("build-task-bank", "progress=false"))
    w.assert_cwd_clean()
    return w


def sh(*cmd: str) -> subprocess.CompletedProcess:
    """Run a command, output captured, never raising on its exit code."""
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


@pytest.fixture
def mounts():
    """`mount(path, *options)` mounts a tmpfs at `path` (skips the test when that is not allowed here);
    everything mounted is unmounted at teardown."""
    done: list[Path] = []

    def mount(path: Path, *options: str) -> Path:
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root")
        path.mkdir(parents=True, exist_ok=True)
        proc = sh("mount", "-t", "tmpfs", "-o", ",".join(options or ("size=1m",)), "tmpfs", str(path))
        if proc.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
        done.append(path)
        return path

    yield mount
    for path in reversed(done):
        if sh("umount", str(path)).returncode:
            sh("umount", "-l", str(path))


def remount(path: Path, *options: str) -> None:
    """Mount `path` (a tmpfs of `mounts`) again with other options, e.g. read-only."""
    proc = sh("mount", "-o", ",".join(("remount", *options)), str(path))
    assert proc.returncode == 0, proc.stderr



def pytest_configure(config):
    """Under pytest-xdist, compile the kernel in the controller before the workers start, so they load numba's
    cache instead of compiling it side by side (about 40 s each on a fresh clone)."""
    if hasattr(config, "workerinput") or config.getoption("numprocesses", None) in (None, 0):
        return
    _compile_kernel()


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel():
    """Compile the numba kernel once, in this process, before any CLI subprocess needs it.

    numba caches the machine code beside the package (cache=True); without this, every `alsl online-run`
    subprocess of a fresh clone would compile it again, side by side.
    """
    _compile_kernel()


def _compile_kernel():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from alsl_cli.config import OnlineConfig, validate
    from alsl_cli.stages import online_setup

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("online_run", overrides=["method=no_memory", "scenario.horizon=0.1", "scenario.dt=0.01"])
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    cfg = validate(data, OnlineConfig)
    online_setup(cfg).run(cfg)
