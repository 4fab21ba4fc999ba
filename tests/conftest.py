"""Shared fixtures of the CLI, config and pipeline tests.

Every CLI call runs the installed console script `alsl` as a subprocess (so Hydra parses a real argv) in an
empty working folder, with `store.root=<tmp>` so nothing lands in the repository's `runs/`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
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

# The suite compiles one kernel, kernel.py with every branch, instead of a copy per plant and controller (which
# would compile each copy anew, doubling the suite's time); the CLI's subprocesses inherit it.
# tests/test_variants.py checks that the copies a run uses compute exactly what kernel.py computes.
os.environ.setdefault("ALSL_KERNEL", "generic")


@contextmanager
def edited(path):
    """Open an artifact with h5py to change it, then reseal it, as a repair tool would (an unsealed edit reads as
    damage): the readers' own checks then see the change."""
    import h5py

    from alsl_cli.pipeline.artifacts import seal

    with h5py.File(path, "r+") as f:
        yield f
    seal(path)

CONF = REPO / "alsl_cli" / "conf"
EXAMPLES = REPO / "examples"   # the worked user plant (README "Bring your own plant")


def online_config(*overrides):
    """The validated OnlineConfig of `online_run` composed with `overrides` (Hydra's compose API, no CLI)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from alsl_cli.pipeline.config import OnlineConfig, validate

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("online_run", overrides=list(overrides))
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    return validate(data, OnlineConfig)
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
        return alsl(self._args(args, root), self.cwd, debug=debug)

    def here(self, *args) -> subprocess.CompletedProcess:
        """As `run`, in this process (conftest.here)."""
        args = self._args(args, True)
        return here(args, self.cwd)

    def typer(self, *args, root: bool = True) -> subprocess.CompletedProcess:
        """As `run`, through the CLI's typer app in this process (`invoke`): for what never reaches Hydra (check-config,
        inspect, --help), the console script's own code path."""
        args = self._args(args, root)
        previous = os.getcwd()
        os.chdir(self.cwd)
        try:
            return invoke(*args)
        finally:
            os.chdir(previous)

    def _args(self, args, root: bool) -> list[str]:
        args = [str(a) for a in args]
        if root and args and args[0] in (*STAGES, "check-config"):
            args.append(f"store.root={self.root}")
        self.calls.append(args)
        return args

    def assert_cwd_clean(self):
        left = sorted(p.name for p in self.cwd.iterdir())
        assert left == [], f"alsl wrote {left} into its working folder (calls: {self.calls})"


class Trained(Workspace):
    """The shared trained store (fixture `trained`): read-only."""

    def copy(self, base: Path) -> Workspace:
        """A new workspace under `base` whose store holds a copy of the trained offline tasks and bank."""
        w = _workspace(base)
        for part in ("offline", "bank"):
            shutil.copytree(self.root / part, w.root / part)
        return w


def in_process(base: Path, cases: dict[str, list]) -> dict[str, tuple[Workspace, subprocess.CompletedProcess]]:
    """Like run_batch, but each call through the CLI's typer app in this process (typer's CliRunner): for calls
    the preflight refuses before Hydra runs (a bad config), the same code path as the console script, without
    the second or so a subprocess takes to start."""
    from typer.testing import CliRunner

    from alsl_cli.cli.app import app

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


def here(args, cwd: Path) -> subprocess.CompletedProcess:
    """Like `alsl(args, cwd)`, but in this process. A stage call is composed as the CLI's preflight composes it,
    then run through the stage's own entry (`main` of alsl_cli.cli.commands.<stage> without @hydra.main: run_stage's
    validation, the stage, its one error line and exit code); anything else (`inspect`, `check-config`) goes
    through the typer app, as `invoke`. For calls refused inside a stage (a damaged or foreign artifact, another
    config): the console script's path after Hydra, without the two seconds a subprocess takes to start. Hydra's
    own part (logs, job folders, sweeps) needs the real `alsl`."""
    import importlib
    from contextlib import redirect_stderr, redirect_stdout
    from io import StringIO

    from alsl_cli.cli.app import STAGES, _task_alias, compose_config

    args = [str(a) for a in args]
    if args[0] not in STAGES:
        return invoke(*args)
    module = STAGES[args[0]][0]
    entry = importlib.import_module(f"alsl_cli.cli.commands.{module}").main.__wrapped__
    stdout, stderr, code = StringIO(), StringIO(), 0
    previous = os.getcwd()
    os.chdir(cwd)
    try:
        with redirect_stdout(stdout), redirect_stderr(stderr):
            entry(compose_config(module, [_task_alias(a, args[0]) for a in args[1:]]))
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 1
    finally:
        os.chdir(previous)
    return subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue())


def in_stage(base: Path, cases: dict[str, list], prepare=None) -> dict[str, tuple[Workspace,
                                                                               subprocess.CompletedProcess]]:
    """Like run_batch, but each call in this process (`here`), one after another."""
    out = {}
    for key, args in cases.items():
        space = _workspace(base / key)
        if prepare and key in prepare:
            prepare[key](space)
        root = [f"store.root={space.root}"] if str(args[0]) in (*STAGES, "check-config") else []
        out[key] = (space, here([*args, *root], space.cwd))
    return out


def invoke(*args) -> subprocess.CompletedProcess:
    """`alsl *args` through the CLI's typer app in this process (typer's CliRunner), for a command that never
    reaches Hydra (`inspect`): the same code path as the console script, without a subprocess start."""
    from typer.testing import CliRunner

    from alsl_cli.cli.app import app

    argv = [str(a) for a in args]
    result = CliRunner().invoke(app, argv)
    return subprocess.CompletedProcess(argv, result.exit_code, result.stdout, result.stderr)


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


# ------------------------------------------------------------------ the trained store, one for the whole session
# Built once per session, not once per xdist worker: the first process whose collection holds a test that uses
# `trained` claims a folder in the base temp all workers share and builds the store there in a background thread
# (two CLI subprocesses) while its tests go on; every `trained` fixture waits for the result file. The store is
# read-only for tests: its listing (sizes and mtimes) is checked against the one recorded when it was built.
TRAINED_CALLS = (("offline-train", "-m", "task=glob(task*)", *SHORT_TASK, "progress=false"),
                 ("build-task-bank", "progress=false"))
_trained_builder: list = []


def _listing(root: Path) -> dict[str, list[int]]:
    return {str(p.relative_to(root)): [p.stat().st_size, p.stat().st_mtime_ns]
            for p in sorted(root.rglob("*")) if p.is_file()}


def _trained_dir(config) -> Path:
    base = config._tmp_path_factory.getbasetemp()
    return (base.parent if hasattr(config, "workerinput") else base) / "alsl-trained"


def _build_trained(folder: Path, config) -> None:
    w = _workspace(folder)
    result = {"ok": True, "log": ""}
    try:
        _kernel_ready(config)   # the store's CLI calls load the compiled kernel, never compile it side by side
        for call in TRAINED_CALLS:
            proc = w.run(*call)
            result["log"] += f"$ alsl {' '.join(call)}\nexit {proc.returncode}\n{proc.stdout}\n{proc.stderr}\n"
            if proc.returncode:
                result["ok"] = False
                break
        left = sorted(p.name for p in w.cwd.iterdir())
        if result["ok"] and left:
            result.update(ok=False, log=result["log"] + f"alsl wrote {left} into its working folder")
        if result["ok"]:
            result["listing"] = _listing(w.root)
    except BaseException as err:  # the fixture must hear of it, or it waits for ever
        result.update(ok=False, log=result["log"] + f"building the trained store failed: {err!r}")
    tmp = folder / "result.json.tmp"
    tmp.write_text(json.dumps(result))
    tmp.rename(folder / "result.json")


def _start_trained(config) -> None:
    folder = _trained_dir(config)
    try:
        folder.mkdir(parents=True)
    except FileExistsError:   # another worker builds it
        return
    thread = threading.Thread(target=_build_trained, args=(folder, config), name="alsl-trained", daemon=True)
    thread.start()
    _trained_builder.append(thread)


@pytest.hookimpl(trylast=True)   # after -k/-m and the other plugins have deselected theirs
def pytest_collection_modifyitems(session, config, items):
    if config.option.collectonly:
        return
    # A stable sort, the same in every xdist worker: first the files that never run the kernel (they keep the
    # workers busy while it compiles), last those that need the trained store (while it is built).
    waits = {item.path for item in items if "trained" in getattr(item, "fixturenames", ())}
    items.sort(key=lambda item: (item.get_closest_marker("kernel_free") is None, item.path in waits))
    if waits:
        if not hasattr(config, "workerinput"):
            _kernel_ready(config)   # without xdist: compile here, not side by side with the store's CLI calls
        _start_trained(config)


def pytest_unconfigure(config):
    for thread in _trained_builder:   # never leave the build's subprocesses running past the session
        thread.join()
    for proc in _kernel_compiler:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="session")
def trained(request):
    """A store with all ten offline tasks trained short (one -m glob sweep) and the default bank built.

    Shared by every test of the session (and every xdist worker): read-only for tests, copy a file (or use
    `trained.copy(path)`) before changing it; the teardown fails if a test wrote into it.
    """
    folder = _trained_dir(request.config)
    if not folder.exists():   # a test collected after the collection hook ran (e.g. requested dynamically)
        _start_trained(request.config)
    result_file = folder / "result.json"
    deadline = time.monotonic() + 900
    while not result_file.exists():
        assert time.monotonic() < deadline, f"the trained store in {folder} was not built within 900 s"
        time.sleep(0.2)
    result = json.loads(result_file.read_text())
    if not result["ok"]:
        pytest.fail(f"building the trained store failed:\n{result['log']}", pytrace=False)
    w = Trained(folder / "cwd", folder / "store")
    yield w
    now, then = _listing(w.root), result["listing"]
    changed = sorted(k for k in now.keys() | then.keys() if now.get(k) != then.get(k))
    assert not changed, f"a test wrote into the shared trained store {w.root}: {changed[:10]}"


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



# ------------------------------------------------------------------ the numba kernel, compiled once per session
# numba caches the kernel's machine code beside the package (cache=True); on a fresh clone nothing is cached, and
# every process that runs the kernel would compile it (about 25 s each). Under pytest-xdist the controller compiles
# it in a subprocess while the workers run the test files that never run it (`pytestmark =
# pytest.mark.kernel_free`, sorted first); every other test, and the trained store's build, waits for the result
# file. Without xdist the session compiles it in process before the first test that needs it.
_kernel_compiler: list = []
_kernel_state: dict = {}


def _kernel_file(config) -> Path:
    base = config._tmp_path_factory.getbasetemp()
    return (base.parent if hasattr(config, "workerinput") else base) / "alsl-kernel.json"


def _xdist(config) -> bool:
    return hasattr(config, "workerinput") or config.getoption("numprocesses", None) not in (None, 0)


@pytest.hookimpl(trylast=True)   # after the tmp_path plugin has set up the base temp
def pytest_configure(config):
    config.addinivalue_line("markers", "kernel_free: the module's tests never run the numba kernel (in process or "
                                       "through alsl), so they need not wait for it to compile")
    config.addinivalue_line("markers", "slow: a long end-to-end test (real sweeps, signals, installs, whole pipelines "
                                       "through the CLI): `make test` skips it, `make test-slow` and CI run it")
    if hasattr(config, "workerinput") or not _xdist(config):
        return
    result = _kernel_file(config)
    _kernel_compiler.append(subprocess.Popen([sys.executable, __file__, "--compile-kernel", str(result)],
                                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))


def _kernel_ready(config) -> None:
    """Return once the kernel is compiled (numba's cache holds it); fail the test if compiling it failed."""
    if _kernel_state.get("ok"):
        return
    if not _xdist(config):
        _compile_kernel()
        _kernel_state["ok"] = True
        return
    result = _kernel_file(config)
    deadline = time.monotonic() + 900
    while not result.exists():
        assert time.monotonic() < deadline, f"the kernel was not compiled within 900 s ({result})"
        time.sleep(0.1)
    outcome = json.loads(result.read_text())
    if not outcome["ok"]:
        pytest.fail(f"compiling the numba kernel failed:\n{outcome['log']}", pytrace=False)
    _kernel_state["ok"] = True


@pytest.fixture(autouse=True)
def compiled_kernel(request):
    """Every test not marked kernel_free starts once the kernel is compiled."""
    if request.node.get_closest_marker("kernel_free") is None:
        _kernel_ready(request.config)


def _compile_kernel():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from alsl_cli.pipeline.config import OnlineConfig, validate
    from alsl_cli.pipeline.stages import online_setup

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("online_run", overrides=["method=no_memory", "scenario.horizon=0.1", "scenario.dt=0.01"])
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    cfg = validate(data, OnlineConfig)
    online_setup(cfg).run(cfg)


if __name__ == "__main__":   # python tests/conftest.py --compile-kernel RESULT: the controller's compile subprocess
    import traceback

    target = Path(sys.argv[sys.argv.index("--compile-kernel") + 1])
    try:
        _compile_kernel()
        outcome = {"ok": True, "log": ""}
    except BaseException:
        outcome = {"ok": False, "log": traceback.format_exc()}
    target.with_suffix(".tmp").write_text(json.dumps(outcome))
    target.with_suffix(".tmp").rename(target)
