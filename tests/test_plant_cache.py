"""The generated-module cache is verified, private and optional; a compiled user plant's key covers what it reads.

Issue 24, item 2 (alsl_cli.engine.userplant, variants, compiling): a cached module that is edited, empty or
half-written is rebuilt from its text (one warning line naming it), never imported, and what runs is the
generated text; it is written with fsync before its rename; a cache folder others can write to, or one that
cannot be written (read-only, full disk), is not used: the plant compiles from memory and the kernel copy is
kernel.py, each with one warning line; numba's own cache errors (a full disk, a truncated index) degrade the same
way. The compiled plant's key covers the values of the constants and the modules its f and g read; a closure is
refused; the numpy check runs at states over magnitudes up to 100 and over a run's own state range.
"""

from __future__ import annotations

import errno
import importlib
import importlib.util
import os
import sys
import textwrap

import numpy as np
import pytest

from alsl_cli.engine import compiling, userplant, variants

pytestmark = [pytest.mark.kernel_free,   # plants' f and g compile, the kernel never runs
              pytest.mark.filterwarnings("ignore:First-class function type feature is experimental")]

PLANT = '''
from dataclasses import dataclass

import numpy as np

from alsl_cli.model.plants import Plant
from {consts} import K


@dataclass(frozen=True)
class Drift(Plant):
    """x' = -K x + u (K from module {consts}, read from $ALSL_TEST_K when it was imported)."""

    n: int = 2
    m: int = 2

    def f(self, x):
        x = np.asarray(x, dtype=float)
        return -K * x

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.eye(2), x.shape[:-1] + (2, 2))


def factory(k):
    @dataclass(frozen=True)
    class Made(Plant):
        """f reads k from the factory's call (a closure), and the module has a K of its own."""

        n: int = 2
        m: int = 2

        def f(self, x):
            x = np.asarray(x, dtype=float)
            return -k * np.tanh(x)

        def g(self, x):
            x = np.asarray(x, dtype=float)
            return np.broadcast_to(np.eye(2), x.shape[:-1] + (2, 2))

    return Made
'''

CONSTS = '''
import os

K = float(os.environ.get("ALSL_TEST_K", "0.5"))
'''


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """A fresh cache folder (ALSL_PLANT_CACHE) and fresh per-process memos; warnings shown again."""
    folder = tmp_path / "cache"
    monkeypatch.setenv(userplant.CACHE_ENV, str(folder))
    monkeypatch.setenv(variants.KERNEL_ENV, "variant")
    for memo in ("_LOADED", "_RESULTS", "_FOLDERS"):
        monkeypatch.setattr(userplant, memo, {})
    monkeypatch.setattr(compiling, "_WARNED", set())
    before = set(sys.modules)
    yield folder
    for name in set(sys.modules) - before:
        if name.startswith("alsl_kernel_") or name.startswith("alsl_plant_"):
            sys.modules.pop(name, None)


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """Import a user plant module (and its constants module) written into tmp_path, named uniquely."""
    monkeypatch.syspath_prepend(str(tmp_path))
    made = []

    def load(tag: str, k: str = "0.5"):
        consts, plant = f"alsl_test_consts_{tag}", f"alsl_test_plant_{tag}"
        (tmp_path / f"{consts}.py").write_text(CONSTS)
        (tmp_path / f"{plant}.py").write_text(textwrap.dedent(PLANT.format(consts=consts)))
        monkeypatch.setenv("ALSL_TEST_K", k)
        for name in (consts, plant):
            sys.modules.pop(name, None)
        importlib.invalidate_caches()
        made.extend((consts, plant))
        return importlib.import_module(plant)

    yield load
    for name in made:
        sys.modules.pop(name, None)


def _one_warning(err: str, *needles: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("alsl: warning: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# ---------------------------------------------------------------- generated modules are verified before import
SWITCHES = {name: name == "PLANT_UAV" for name in variants.SWITCHES}


def _copy_file(folder):
    (path,) = folder.glob("alsl_kernel_*.py")
    return path


def _reload_copy(fresh):
    """The kernel copy, loaded again as by the next process (nothing memoised)."""
    userplant._LOADED.clear()
    for name in [n for n in sys.modules if n.startswith("alsl_kernel_")]:
        sys.modules.pop(name)
    return variants.kernel_for(SWITCHES)


def test_code_added_to_a_cached_kernel_copy_never_runs(fresh, capsys):
    first = variants.kernel_for(SWITCHES)
    path = _copy_file(fresh)
    text = path.read_text()
    path.write_text(text + "\nimport os\nos.environ['ALSL_TEST_PWNED'] = '1'\nPWNED = True\n")
    again = _reload_copy(fresh)
    assert "ALSL_TEST_PWNED" not in os.environ and not hasattr(again, "PWNED")
    assert again.__name__ == first.__name__ and path.read_text() == text   # rebuilt from its text
    _one_warning(capsys.readouterr().err, str(path), "edited or half-written", "rebuilt")


@pytest.mark.parametrize("held", ["", "def adv"], ids=["empty", "half-written"])
def test_an_empty_or_half_written_kernel_copy_is_rebuilt(fresh, capsys, held):
    variants.kernel_for(SWITCHES)
    path = _copy_file(fresh)
    text = path.read_text()
    path.write_text(held)
    again = _reload_copy(fresh)
    assert hasattr(again, "advance") and path.read_text() == text   # was: no attribute 'advance', exit 70
    _one_warning(capsys.readouterr().err, str(path), "empty" if not held else "half-written")


def test_wrong_math_in_a_cached_module_is_not_what_runs(fresh, capsys):
    fresh.mkdir(mode=0o700)
    text = "def twice(x):\n    return 2 * x\n"
    path = fresh / "alsl_plant_math.py"
    path.write_text(text.replace("2 * x", "3 * x"))
    mod = userplant.load_generated("alsl_plant_math", text, str(fresh))
    assert mod.twice(5) == 10 and path.read_text() == text
    _one_warning(capsys.readouterr().err, str(path))


def test_a_module_is_fsynced_before_its_rename(fresh, monkeypatch):
    fresh.mkdir(mode=0o700)
    calls = []
    fsync, replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append(("replace", str(b))), replace(a, b))[1])
    userplant.load_generated("alsl_plant_synced", "X = 1\n", str(fresh))
    target = str(fresh / "alsl_plant_synced.py")
    names = [c[0] for c in calls]
    i = names.index("replace")
    assert calls[i] == ("replace", target)
    assert names[:i] == ["fsync"] and calls[0][1].startswith(target + ".")   # the temporary file's data first
    assert ("fsync", str(fresh)) in calls[i + 1:]   # then the folder's entry


# ---------------------------------------------------------------- the folder: private, and optional
def test_a_folder_others_can_write_to_is_refused_and_the_plant_compiles_without_it(fresh, capsys, monkeypatch,
                                                                                    user_module):
    fresh.mkdir()
    fresh.chmod(0o777)
    plant = user_module("open").Drift()
    cp, why = userplant.compile_plant(plant)
    assert why is None and cp.path.startswith("<alsl generated")
    assert list(fresh.iterdir()) == []   # nothing written into, nor imported from, the refused folder
    x, out = np.array([3.0, -40.0]), np.zeros(2)
    cp.module.f_into(x, cp.theta, out)
    np.testing.assert_array_equal(out, plant.f(x))
    assert variants.kernel_for(SWITCHES) is variants.kernel   # the kernel copy: kernel.py itself
    _one_warning(capsys.readouterr().err, f"the plant cache folder {fresh} is refused", "others can write to it",
                 "compiling without it")
    # a full disk: the module cannot be written, the plant compiles from memory (the same module: no recompile)
    safe = fresh.parent / "safe"
    monkeypatch.setenv(userplant.CACHE_ENV, str(safe))
    replace = os.replace

    def full(a, b):
        if str(b).startswith(str(safe)):
            raise OSError(errno.ENOSPC, "No space left on device")
        return replace(a, b)

    monkeypatch.setattr(os, "replace", full)
    userplant._RESULTS.clear()
    again, why = userplant.compile_plant(plant)
    assert why is None and again.module is cp.module   # was: the numpy engine
    assert not list(safe.glob("*.py")) and not list(safe.glob("*.tmp"))
    _one_warning(capsys.readouterr().err, f"the plant cache folder {safe} cannot be written",
                 "No space left on device", "compiling without it")


@pytest.mark.parametrize("private", [True, False], ids=["own group (umask 002)", "shared group"])
def test_a_group_writable_folder_is_used_only_when_the_group_is_the_user_s_own(fresh, capsys, monkeypatch,
                                                                               private):
    fresh.mkdir()
    fresh.chmod(0o770)
    monkeypatch.setattr(compiling, "_private_group", lambda gid: private)
    assert userplant.cache_folder() == (str(fresh) if private else None)
    err = capsys.readouterr().err
    if private:
        assert err == ""
    else:
        _one_warning(err, str(fresh), "others can write to it (drwxrwx---)")


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a folder to another user needs root")
def test_a_folder_of_another_user_is_refused(fresh, capsys):
    fresh.mkdir(mode=0o700)
    os.chown(fresh, 65534, 65534)
    assert userplant.cache_folder() is None
    _one_warning(capsys.readouterr().err, str(fresh), "owned by another user (uid 65534")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_folder_is_compiled_without(fresh, capsys):
    fresh.mkdir(mode=0o500)
    assert userplant.cache_folder() is None and variants.kernel_for(SWITCHES) is variants.kernel
    _one_warning(capsys.readouterr().err, str(fresh), "cannot be written")


def test_a_read_only_file_system_is_compiled_without(fresh, capsys, monkeypatch):
    """As root (who writes into a chmod 500 folder) too: the probe's write fails as on a read-only mount."""
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(userplant.tempfile, "TemporaryFile", read_only)
    assert userplant.cache_folder() is None and variants.kernel_for(SWITCHES) is variants.kernel
    _one_warning(capsys.readouterr().err, f"the plant cache folder {fresh} is refused",
                 "it cannot be written (Read-only file system)", "compiling without it")


NJIT = '''
from numba import njit


@njit(cache=True)
def inc(x):
    return x + 1
'''


def _cached_function(tmp_path, name):
    """A fresh dispatcher of an njit(cache=True) function in a module file of its own (its numba cache beside it)."""
    path = tmp_path / f"{name}.py"
    if not path.exists():
        path.write_text(NJIT)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.inc


def test_numba_s_cache_on_a_full_disk_or_truncated_is_compiled_without(tmp_path, capsys, monkeypatch):
    from numba.core import caching

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(caching.config, "CACHE_DIR", "")
    monkeypatch.setattr(compiling, "_WARNED", set())
    save = caching.IndexDataCacheFile._save_index

    def full(self, overloads):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(caching.IndexDataCacheFile, "_save_index", full)
    assert _cached_function(tmp_path, "alsl_test_full")(1) == 2   # was: OSError, exit 3 naming no path
    _one_warning(capsys.readouterr().err, "numba's cache folder", str(tmp_path / "__pycache__"),
                 "No space left on device")
    monkeypatch.setattr(caching.IndexDataCacheFile, "_save_index", save)
    assert _cached_function(tmp_path, "alsl_test_kept")(1) == 2
    (index,) = (tmp_path / "__pycache__").glob("alsl_test_kept*.nbi")
    index.write_bytes(index.read_bytes()[:7])   # a truncated index (a crash mid-write)
    assert _cached_function(tmp_path, "alsl_test_kept")(2) == 3   # was: an unpickling error, exit 70
    _one_warning(capsys.readouterr().err, "cannot be read back", str(tmp_path / "__pycache__"), "removed")
    assert _cached_function(tmp_path, "alsl_test_kept")(3) == 4   # a good index again: loaded, no line
    assert capsys.readouterr().err == ""


def test_numba_s_cache_in_a_folder_others_can_write_to_is_not_read(tmp_path, capsys, monkeypatch):
    from numba.core import caching

    monkeypatch.setattr(caching.config, "CACHE_DIR", "")
    monkeypatch.setattr(compiling, "_WARNED", set())
    compiling._refused.cache_clear()
    tmp_path.chmod(0o777)
    loaded = []
    load = caching.IndexDataCacheFile.load
    monkeypatch.setattr(caching.IndexDataCacheFile, "load", lambda self, key: loaded.append(key) or load(self, key))
    try:
        assert _cached_function(tmp_path, "alsl_test_open")(1) == 2
    finally:
        compiling._refused.cache_clear()
    assert loaded == [] and not list(tmp_path.glob("__pycache__/*.nb*"))
    _one_warning(capsys.readouterr().err, f"numba's cache folder {tmp_path} is refused", "others can write to it")


# ---------------------------------------------------------------- the key: everything f and g read
@pytest.mark.slow   # two plant compiles (6 s alone, 40 s beside other compiles); the key's digest of a changed
#                    constant is tested fast in test_plant_identity
def test_a_changed_constant_of_an_imported_module_is_compiled_anew(fresh, user_module):
    """K comes from another module, read from an environment variable: the old compiled f must not serve."""
    mod = user_module("env", k="0.5")
    first, why = userplant.compile_plant(mod.Drift())
    assert why is None
    mod = user_module("env", k="2.0")   # the same source files, another value
    userplant._RESULTS.clear()
    plant = mod.Drift()
    second, why = userplant.compile_plant(plant)
    assert why is None and second.path != first.path   # was: the same module, compiled with K = 0.5
    x, out = np.array([1.5, -2.0]), np.zeros(2)
    second.module.f_into(x, second.theta, out)
    np.testing.assert_array_equal(out, plant.f(x))
    np.testing.assert_array_equal(out, -2.0 * x)


def test_an_f_made_by_a_factory_is_not_compiled(fresh, user_module):
    made = user_module("closure").factory(3.0)
    cp, why = userplant.compile_plant(made())
    assert cp is None and "\n" not in why
    assert why.startswith("f does not compile for the compiled engine (it reads k from the function that made it")


class _Fake:
    """A compiled module stand-in: numpy's f and g, wrong for |x| > 5 (as a stale cached f would be)."""

    def __init__(self, plant):
        self.plant = plant

    def f_into(self, x, theta, out):
        out[:] = self.plant.f(x) + (np.max(np.abs(x)) > 5.0)

    def g_into(self, x, theta, out):
        out[:] = self.plant.g(x)


def test_the_numpy_check_sees_a_difference_away_from_the_origin(user_module, monkeypatch):
    from alsl_cli.engine.numba_engine import scenario_reason
    from alsl_cli.engine.state import Grids

    plant = user_module("far").Drift()
    fake = _Fake(plant)
    why = userplant._compare(plant, fake, np.zeros(1), userplant._test_states(plant.n))
    assert why is not None and "differs from numpy's" in why   # was: two states with |x| <= 1, no difference seen
    # over a run's range: desired states between 20 and 30 m
    monkeypatch.setattr(userplant, "compile_plant",
                        lambda p: (userplant.CompiledPlant(None, None, np.zeros(1), 0.0, [], "", fake), None))
    X_d = np.linspace([20.0, 20.0], [30.0, 30.0], 50)
    grids = Grids(*([X_d] * 11))
    why = scenario_reason(plant, grids)
    assert why is not None and "differs from numpy's" in why
    fake.f_into = lambda x, theta, out: out.__setitem__(slice(None), plant.f(x))
    assert scenario_reason(plant, grids) is None
