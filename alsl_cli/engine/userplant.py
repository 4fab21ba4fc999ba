"""A user plant's numpy f(x) and g(x) compiled for the kernel, or one line saying why not.

`compile_plant(plant)` rewrites the source of the plant's `f` and `g` (and of the plant's own methods they call)
with a few meaning-preserving changes that numba needs, writes the result into a generated module in a cache
folder (`cache_dir`) and compiles it there with numba's cache, so the next process loads it. The results are two
numba first-class function values of the fixed types

    F_TYPE = FunctionType(void(float64[::1] x, float64[::1] theta, float64[::1] out))       out (n,)
    G_TYPE = FunctionType(void(float64[::1] x, float64[::1] theta, float64[:, ::1] out))    out (n, m)

which `kernel.advance` takes inside its `dynamics` tuple (kernel code -1 calls them): one compiled `advance`
serves every user plant. theta holds the plant's float parameters, so another value of a parameter reuses the
compiled code. The built-in plants carry `no_f`/`no_g` (never called).

The rewrite (`_Rewrite`): lists in np.concatenate/stack/vstack/hstack/... become tuples; dtype=float/int/bool/
complex (and .astype(float)) become np.float64/...; np.sum/mean/...(..., axis=k, keepdims=True) becomes
np.expand_dims(np.sum(..., axis=k), k); self.helper(...) of the user's own methods becomes a call of that method
compiled as a function. `self` is a named tuple rebuilt from theta (float fields) and literals (int, bool, str
fields and tuples of ints: structure, part of the module's hash). x is handed over as a (1, n) view of the state,
so that x[..., i] stays an array and x.shape[:-1] + (n, m) a batch shape; the wrapper copies row 0 into out. A
user exception at run time gives NaN, which the kernel's divergence check stops at.

The compiled f and g are checked against the numpy ones at test states spread over magnitudes 0.1 to 100 (and
`disagreement` at a scenario's own states): a difference is a fallback too. An f or g that reads variables of the
function that made it (a closure) is not compiled: the generated module would read a module global instead.

The cache (`cache_folder`). A generated module is named by the hash of its text and of everything the user's code
reads (`alsl_cli.model.identity.code_digest`: helpers, imported modules, constants by value). It is written with
fsync before its atomic rename, and before each import its file is compared with the text alsl generates: an
empty, half-written or edited module is rewritten (one warning line naming it), never imported; what runs is
always the generated text itself. A folder others can write to, or one that cannot be written, is not used (one
warning line): the module is then compiled from memory, without numba's cache.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import hashlib
import inspect
import linecache
import os
import re
import sys
import tempfile
import textwrap
import time
import types as pytypes
import warnings
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, types
from numba.core import errors as nb_errors
from numba.core.types.function_type import CompileResultWAP
from numba.extending import overload

from alsl_cli.engine import compiling
from alsl_cli.model.identity import code_digest

__all__ = ["F_SIG", "G_SIG", "F_TYPE", "G_TYPE", "CompiledPlant", "compile_plant", "cache_dir", "cache_folder",
           "no_f", "no_g", "builtin_functions", "CACHE_ENV", "load_generated", "disagreement"]

compiling.guard_numba_cache()   # before the first compile below: numba's cache errors degrade to no cache

F_SIG = types.void(types.float64[::1], types.float64[::1], types.float64[::1])
G_SIG = types.void(types.float64[::1], types.float64[::1], types.float64[:, ::1])
F_TYPE = types.FunctionType(F_SIG)
G_TYPE = types.FunctionType(G_SIG)

# the folder of the generated modules: this variable, else $NUMBA_CACHE_DIR/alsl_plants, else ~/.cache/alsl/plants
CACHE_ENV = "ALSL_PLANT_CACHE"

_STACKERS = {"concatenate", "stack", "vstack", "hstack", "dstack", "column_stack", "row_stack", "block"}
_REDUCERS = {"sum", "mean", "prod", "min", "max", "amin", "amax", "any", "all"}
_DTYPES = {"float": "float64", "int": "int64", "bool": "bool_", "complex": "complex128"}
_NP = "__alsl_np"   # the name the rewrite adds to the generated module's globals for numpy


@njit(F_SIG, cache=True)
def no_f(x, theta, out):
    """The f a built-in plant carries in `Dynamics.f_fn`: never called (its kernel code selects its own branch).

    numpy twin: none (a placeholder of F_SIG).
    """
    pass


@njit(G_SIG, cache=True)
def no_g(x, theta, out):
    """The g a built-in plant carries in `Dynamics.g_fn`: never called.

    numpy twin: none (a placeholder of G_SIG).
    """
    pass


def builtin_functions() -> tuple:
    """The (f, g) function values a built-in plant packs: `no_f` and `no_g` as F_TYPE and G_TYPE values.

    Returns
    -------
    tuple of CompileResultWAP
    """
    return CompileResultWAP(no_f.overloads[F_SIG.args]), CompileResultWAP(no_g.overloads[G_SIG.args])


class CompiledPlant(NamedTuple):
    """A user plant's compiled f and g.

    Attributes
    ----------
    f_fn, g_fn : CompileResultWAP
        The first-class function values (F_TYPE, G_TYPE) the kernel calls.
    theta : ndarray
        The plant's float parameters, in the generated module's order (the kernel's `params`).
    compile_s : float
        The seconds `compile_plant` took (compiling, or loading from the cache).
    changes : list of str
        The rewrites applied to the user's source.
    path : str
        The generated module's file.
    module : module
        The generated module (its dispatchers `f_into`, `g_into` are callable from Python).
    """

    f_fn: object
    g_fn: object
    theta: np.ndarray
    compile_s: float
    changes: list
    path: str
    module: object


class _Rewrite(ast.NodeTransformer):
    """The small, meaning-preserving rewrites that make numpy-style plant code numba-compilable."""

    def __init__(self, self_name=None, methods=()):
        self.changes: list[str] = []
        self.self_name, self.methods = self_name, set(methods)
        self.needed: set[str] = set()   # the plant's own methods this code calls as self.<name>(...)

    @staticmethod
    def _np_attr(name):
        return ast.Attribute(value=ast.Name(id=_NP, ctx=ast.Load()), attr=name, ctx=ast.Load())

    def _dtype(self, node):
        if isinstance(node, ast.Name) and node.id in _DTYPES:
            self.changes.append(f"dtype={node.id} -> np.{_DTYPES[node.id]}")
            return self._np_attr(_DTYPES[node.id])
        return node

    def visit_Call(self, node):
        """Rewrite one call (after its arguments)."""
        self.generic_visit(node)
        fn = node.func
        name = fn.attr if isinstance(fn, ast.Attribute) else None
        if name in self.methods and isinstance(fn.value, ast.Name) and fn.value.id == self.self_name:
            # self.helper(a) -> __alsl_m_helper(self, a): the helper method is compiled as a function too
            self.needed.add(name)
            self.changes.append(f"self.{name}(...) -> {name}(self, ...)")
            node.func = ast.Name(id=f"__alsl_m_{name}", ctx=ast.Load())
            node.args = [ast.Name(id=self.self_name, ctx=ast.Load()), *node.args]
            return node
        for kw in node.keywords:
            if kw.arg == "dtype":
                kw.value = self._dtype(kw.value)
        if name == "astype" and node.args:
            node.args[0] = self._dtype(node.args[0])
        if name in _STACKERS and node.args and isinstance(node.args[0], ast.List):
            self.changes.append(f"{name}([...]) -> {name}((...))")
            node.args[0] = ast.Tuple(elts=node.args[0].elts, ctx=ast.Load())
        if name in _REDUCERS:
            kd = [k for k in node.keywords if k.arg == "keepdims"]
            ax = [k for k in node.keywords if k.arg == "axis"]
            if kd and isinstance(kd[0].value, ast.Constant) and kd[0].value.value is True and ax:
                axis = ax[0].value
                node.keywords = [k for k in node.keywords if k.arg != "keepdims"]
                self.changes.append(f"{name}(..., keepdims=True) -> expand_dims({name}(...))")
                return ast.Call(func=self._np_attr("expand_dims"), args=[node, axis], keywords=[])
        return node


def _copy_into(r, out):   # pragma: no cover - replaced by the overload
    """Row 0 of the user's batched result r into out (compiled code only)."""
    raise NotImplementedError


@overload(_copy_into)
def _copy_into_impl(r, out):
    """Row 0 of the user's batched result r (1, ...) into out; a result without the batch axis as it is."""
    if isinstance(r, types.Array):
        if r.ndim == out.ndim + 1:
            if out.ndim == 1:
                def impl(r, out):
                    for i in range(out.shape[0]):
                        out[i] = r[0, i]
                return impl

            def impl(r, out):
                for i in range(out.shape[0]):
                    for j in range(out.shape[1]):
                        out[i, j] = r[0, i, j]
            return impl
        if r.ndim == out.ndim:
            if out.ndim == 1:
                def impl(r, out):
                    for i in range(out.shape[0]):
                        out[i] = r[i]
                return impl

            def impl(r, out):
                for i in range(out.shape[0]):
                    for j in range(out.shape[1]):
                        out[i, j] = r[i, j]
            return impl
    return None   # anything else: no implementation, a typing error, the numpy engine


class _NotCompiled(Exception):
    """A method the rewrite does not compile, with the clause that says why."""


def _rewrite_source(func, new_name, methods=()):
    """The rewritten source of a method as a module-level function `new_name`, the changes, the methods it calls.

    A method that reads variables of the function that defined it (a closure: a class made by a factory) is
    refused: compiled at module level, the names would be the module's globals, not the closure's values.
    """
    if func.__code__.co_freevars:
        raise _NotCompiled(f"it reads {', '.join(func.__code__.co_freevars)} from the function that made it (a "
                           "closure); the compiled engine compiles module-level code only")
    tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    fdef = tree.body[0]
    if not isinstance(fdef, ast.FunctionDef) or not fdef.args.args:
        raise TypeError(f"{func.__qualname__} is not a plain method def")
    fdef.decorator_list = []
    fdef.name = new_name
    rw = _Rewrite(fdef.args.args[0].arg, methods)
    tree = ast.fix_missing_locations(rw.visit(tree))
    return ast.unparse(tree), rw.changes, rw.needed


def _user_methods(cls) -> dict:
    """The plain methods the user's classes define (not alsl's), by name."""
    out = {}
    for klass in reversed(cls.__mro__):
        if klass.__module__.startswith("alsl_cli.") or klass is object:
            continue
        for k, v in vars(klass).items():
            if inspect.isfunction(v) and not k.startswith("__"):
                out[k] = v
    return out


def _sources(cls):
    """The rewritten f, g and every method they call on self (transitively), as module-level functions."""
    methods = _user_methods(cls)
    done, todo, srcs, changes = set(), [("f", "__alsl_user_f"), ("g", "__alsl_user_g")], [], []
    while todo:
        meth, new_name = todo.pop(0)
        if new_name in done:
            continue
        done.add(new_name)
        src, ch, needed = _rewrite_source(getattr(cls, meth), new_name, methods)
        srcs.append(src)
        changes += [f"{meth}: {c}" for c in ch]
        todo += [(m, f"__alsl_m_{m}") for m in sorted(needed)]
    return srcs, changes


class _Layout:
    """How `self` is rebuilt inside the compiled code: float fields from theta, the rest frozen as literals.

    Float scalars, tuples of floats and float arrays are read from theta; ints, bools, strings, None and tuples
    of ints are structure, written into the generated module as literals. A field of any other kind is left out:
    code that reads it does not compile, and the plant falls back.
    """

    def __init__(self, plant):
        self.names, self.exprs, self.theta = [], [], []
        k = 0
        for fld in dataclasses.fields(plant):
            v = getattr(plant, fld.name)
            if isinstance(v, list):
                v = tuple(v)
            expr = None
            if isinstance(v, float | np.floating):
                expr, vals = f"theta[{k}]", [float(v)]
            elif isinstance(v, tuple) and v and all(isinstance(e, float | np.floating) for e in v):
                expr, vals = "(" + "".join(f"theta[{k + i}], " for i in range(len(v))) + ")", [float(e) for e in v]
            elif isinstance(v, np.ndarray) and v.dtype.kind in "biuf" and v.size:
                shape = tuple(int(s) for s in v.shape)
                expr = f"theta[{k}:{k + v.size}].reshape({shape!r})" if v.ndim > 1 else f"theta[{k}:{k + v.size}]"
                vals = [float(e) for e in np.asarray(v, dtype=float).ravel()]
            elif isinstance(v, bool | int | str | np.integer) or v is None or (
                    isinstance(v, tuple) and all(isinstance(e, int | str) and not isinstance(e, bool) for e in v)):
                lit = repr(v.item() if isinstance(v, np.integer) else v)
                try:
                    if ast.literal_eval(lit) == v:
                        expr, vals = lit, []
                except (ValueError, SyntaxError):
                    pass
            if expr is None:
                continue
            self.names.append(fld.name)
            self.exprs.append(expr)
            self.theta += vals
            k += len(vals)
        self.theta = np.asarray(self.theta if self.theta else [0.0], dtype=float)


def _module_text(cls, plant, layout, srcs, cached: bool) -> str:
    """The generated module: the user's globals, `self` from theta, the rewritten methods, the two wrappers.

    `cached`: compiled with numba's cache (the module is a file in the cache folder), else without (from memory).
    """
    mod = cls.__module__
    exprs = ", ".join(layout.exprs) + ("," if len(layout.exprs) == 1 else "")
    methods = "".join(f"@__alsl_njit(cache={cached})\n" + src + "\n\n\n" for src in srcs)
    wrappers = "".join(f'''
@__alsl_njit(__alsl_up.{s}_SIG, cache={cached})
def {w}_into(x, theta, out):
    try:
        r = __alsl_user_{w}(__alsl_self(theta), x.reshape((1, {plant.n})))
        __alsl_up._copy_into(r, out)
    except Exception:   # the user's code raised: NaN, which the kernel's divergence check stops at
        out[:] = __alsl_np.nan

''' for s, w in (("F", "f"), ("G", "g")))
    return f'''"""GENERATED by alsl_cli.engine.userplant for {mod}:{cls.__qualname__}: do not edit (delete to rebuild)."""
import sys as __alsl_sys
import numpy as __alsl_np
from numba import njit as __alsl_njit
from collections import namedtuple as __alsl_namedtuple
from alsl_cli.engine import userplant as __alsl_up

# the user's module globals (np, math, constants, its own njit helpers), as the methods see them
globals().update({{k: v for k, v in vars(__alsl_sys.modules[{mod!r}]).items() if not k.startswith("__")}})

__alsl_P = __alsl_namedtuple("__alsl_P", {tuple(layout.names)!r})
__alsl_P.__module__ = __name__


@__alsl_njit(cache={cached}, inline="always")
def __alsl_self(theta):
    return __alsl_P({exprs})


{methods}{wrappers}'''


_LOADED: dict = {}    # the generated modules loaded in this process, by (folder or None, name)
_RESULTS: dict = {}   # compile_plant's answers in this process, by (class, repr of the plant, cache folder)
_FOLDERS: dict = {}   # cache_folder's answer in this process, by folder
with open(__file__, encoding="utf-8") as _fh:
    _SELF_SOURCE = _fh.read()   # _copy_into and the wrappers' text: not tracked by numba's cache


def cache_dir() -> str:
    """The folder of the generated modules (and numba's cache of them), as configured.

    $ALSL_PLANT_CACHE, else $NUMBA_CACHE_DIR/alsl_plants, else ~/.cache/alsl/plants. Safe to share between
    processes and clones: a module's name is the hash of everything it depends on, it is written atomically, and
    its text is verified before each import (`load_generated`). `cache_folder` says whether it can be used.

    Returns
    -------
    str
    """
    if os.environ.get(CACHE_ENV):
        return os.environ[CACHE_ENV]
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.path.join(os.environ["NUMBA_CACHE_DIR"], "alsl_plants")
    return os.path.join(os.path.expanduser("~"), ".cache", "alsl", "plants")


def cache_folder() -> str | None:
    """`cache_dir`, created (for this user only) if it is not there, or None when it cannot be used.

    Not used, with one warning line naming it: a folder others can write to (`compiling.unsafe`: they could
    replace the code alsl runs) and one that cannot be written (read-only, full, a file in its path). Generated
    modules are then compiled from memory, without a cache. Memoised per process and folder.

    Returns
    -------
    str or None
    """
    folder = cache_dir()
    if folder not in _FOLDERS:
        why = None
        try:
            os.makedirs(folder, mode=0o700, exist_ok=True)
            why = compiling.unsafe(folder)
            if why is None:
                tempfile.TemporaryFile(dir=folder).close()   # writable (os.access says yes to root on a read-only one)
        except OSError as err:
            why = f"it cannot be written ({err.strerror or type(err).__name__})"
        if why is not None:
            compiling.warn(f"the plant cache folder {folder} is refused, {why}: compiling without it")
        _FOLDERS[folder] = None if why is not None else folder
    return _FOLDERS[folder]


def _write_synced(path: str, data: bytes) -> None:
    """Write `path` atomically: a temporary file, fsync, rename over `path`, fsync of the folder."""
    tmp = None
    try:   # a name of its own per writer (processes and threads may build the same module at once)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path) or ".", prefix=os.path.basename(path) + ".",
                                   suffix=".tmp")
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)   # atomic: a reader sees the old file or the whole new one
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise
    fd = os.open(os.path.dirname(path) or ".", os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _held(path: str, size: int) -> bytes | None:
    """The first size + 1 bytes of `path` (enough to tell it from a text of `size` bytes), None if there is none."""
    try:
        with open(path, "rb") as fh:
            return fh.read(size + 1)
    except FileNotFoundError:
        return None


def load_generated(modname: str, text: str, folder: str | None):
    """The generated module `modname` of source `text`, run from `text` itself; its file in `folder` kept equal to it.

    With a folder (`cache_folder`), the module's file there is what numba's cache is keyed to: it is written
    (fsync, atomic rename) when it is missing, and rewritten, with one warning line naming it, when it is not
    `text` (empty, half-written or edited). Either way the code that runs is compiled from `text`, never read
    from the file (nor from a stale byte-code file beside it). Without a folder the module has no file (its
    source is in `linecache`, for numba's messages) and `text` must not ask numba to cache.

    Memoised per process by folder and name. The module is importable by its name while and after it runs
    (numba's cache index needs a user plant's named tuple class by name) and removed from sys.modules if it fails.
    Used for the user plants' f and g here and the kernel's copies (`variants`).

    Parameters
    ----------
    modname : str
        The module's name, unique to its text (a hash of it and of what it depends on).
    text : str
        Its source.
    folder : str or None
        The cache folder, or None.

    Returns
    -------
    module

    Raises
    ------
    OSError
        If the module's file cannot be written; any error of the module's own code is raised as it is.
    """
    mod = _LOADED.get((folder, modname))
    if mod is not None:
        return mod
    data = text.encode("utf-8")
    if folder is None:
        filename = f"<alsl generated {modname}>"
        linecache.cache[filename] = (len(text), None, text.splitlines(True), filename)
    else:
        filename = os.path.join(folder, modname + ".py")
        held = _held(filename, len(data))
        if held != data:
            if held is not None:
                state = "empty" if not held else "edited or half-written"
                compiling.warn(f"{filename} is not the module alsl generates ({state}): rebuilt from its text")
            _write_synced(filename, data)
    mod = pytypes.ModuleType(modname)
    mod.__file__ = filename
    sys.modules[modname] = mod
    try:
        exec(compile(text, filename, "exec"), mod.__dict__)   # noqa: S102 - alsl's own generated text
    except BaseException:
        sys.modules.pop(modname, None)
        raise
    _LOADED[folder, modname] = mod
    return mod


def _generated(cls, plant, layout, srcs):
    """The plant's generated module: from the cache folder, else (none, or it cannot be written) from memory."""
    deps = code_digest(cls)   # everything the user's f and g read, by value: a changed import or constant too
    folder = cache_folder()
    if folder is not None:
        try:
            return _plant_module(deps, cls, plant, layout, srcs, folder)
        except OSError as err:   # e.g. no space left for the module's file
            compiling.warn(f"the plant cache folder {folder} cannot be written ({err.strerror or type(err).__name__})"
                           ": compiling without it")
    return _plant_module(deps, cls, plant, layout, srcs, None)


def _plant_module(deps: str, cls, plant, layout, srcs, folder: str | None):
    """The generated module in `folder` (numba's cache on) or from memory (None: off), named by its hash."""
    text = _module_text(cls, plant, layout, srcs, cached=folder is not None)
    digest = hashlib.sha256("\0".join((deps, text, _SELF_SOURCE, numba.__version__,
                                       np.__version__)).encode()).hexdigest()[:20]
    return load_generated(f"alsl_plant_{digest}", text, folder)


# the magnitudes of the states the compiled f and g are compared with numpy's at (besides a state near 0.2)
_TEST_SCALES = np.geomspace(0.1, 100.0, 10)


def _test_states(n: int) -> list:
    """The states the compiled f and g are compared with numpy's at: fixed, so the check is reproducible."""
    rng = np.random.default_rng(7)
    return [np.linspace(0.1, 0.3, n), *(s * rng.uniform(-1.0, 1.0, n) for s in _TEST_SCALES)]


def _compare(plant, mod, theta, states) -> str | None:
    """Why the compiled f and g (the module's f_into, g_into) are not numpy's at `states`, or None.

    A state where numpy's f or g raises, or is not finite, is skipped (nothing to compare with); the first of
    the states must not be such (check_plant has called f and g near it).
    """
    for i, x in enumerate(states):
        x = np.ascontiguousarray(x, dtype=float)
        for meth, fn, shape in (("f", mod.f_into, (plant.n,)), ("g", mod.g_into, (plant.n, plant.m))):
            try:
                with np.errstate(all="ignore"):
                    ref = np.asarray(getattr(plant, meth)(x), dtype=float)
            except (Exception, SystemExit) as err:   # noqa: BLE001 - the user's code may raise anything
                if i == 0:
                    return (f"{meth} does not compile for the compiled engine (it failed at a test state: "
                            f"{type(err).__name__}: {err})")
                continue
            if i and not np.all(np.isfinite(ref)):
                continue
            o = np.full(shape, np.nan)
            fn(x, theta, o)
            if ref.shape != shape or not np.allclose(o, ref, rtol=1e-12, atol=1e-12, equal_nan=True):
                return (f"{meth} does not compile for the compiled engine (the compiled result differs "
                        f"from numpy's at x = {np.round(x, 3).tolist()})")
    return None


def disagreement(compiled: CompiledPlant, plant, states) -> str | None:
    """Why `compiled` is not the plant's numpy f and g at `states` (e.g. a scenario's), as `compile_plant`'s reason.

    Parameters
    ----------
    compiled : CompiledPlant
    plant : Plant
    states : ndarray, shape (k, n)

    Returns
    -------
    str or None
    """
    return _compare(plant, compiled.module, compiled.theta, [np.linspace(0.1, 0.3, plant.n), *states])


def compile_plant(plant) -> tuple[CompiledPlant | None, str | None]:
    """The plant's f and g compiled for the kernel, or why not.

    Parameters
    ----------
    plant : Plant
        A dataclass plant whose f and g are numpy code over leading batch axes.

    Returns
    -------
    compiled : CompiledPlant or None
        The function values and theta; None when the plant does not compile.
    reason : str or None
        Why not, one line, as a clause after "plant X's" (e.g. "f does not compile for the compiled engine
        (...)"); None when it compiles.
    """
    try:
        key = (type(plant), repr(plant), cache_dir())
        hit = _RESULTS.get(key)
    except Exception:   # noqa: BLE001 - a plant whose repr fails is compiled every time
        key, hit = None, None
    if hit is None:
        hit = _compile(plant)
        if key is not None:
            _RESULTS[key] = hit
    return hit


def _compile(plant) -> tuple[CompiledPlant | None, str | None]:
    """`compile_plant` without the per-process memo."""
    t0 = time.perf_counter()
    cls = type(plant)
    try:
        layout = _Layout(plant)
        srcs, changes = _sources(cls)
    except _NotCompiled as err:
        return None, f"f does not compile for the compiled engine ({err})"
    except (OSError, TypeError, SyntaxError) as err:
        return None, f"f does not compile for the compiled engine (no source to compile: {err})"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", nb_errors.NumbaWarning)
            # njit(sig) compiles (or loads) f_into and g_into as the module is imported
            mod = _generated(cls, plant, layout, srcs)
    except OSError as err:
        return None, f"f does not compile for the compiled engine (its generated module: {err})"
    except Exception as err:   # noqa: BLE001 - any compile failure means the numpy engine
        meth = "g" if "__alsl_user_g" in str(err) or "g_into" in str(err) else "f"
        return None, _reason(meth, err)
    theta = layout.theta
    # the compiled result must agree with numpy's (a silent difference would be worse than the slow engine)
    why = _compare(plant, mod, theta, _test_states(plant.n))
    if why is not None:
        return None, why
    wf = CompileResultWAP(mod.f_into.overloads[F_SIG.args])
    wg = CompileResultWAP(mod.g_into.overloads[G_SIG.args])
    return CompiledPlant(wf, wg, theta, time.perf_counter() - t0, changes, mod.__file__, mod), None


_SKIP = ("Failed in nopython mode", "During:", "File \"", "^", "- Resolution failure", "- Of which", "Rewrite",
         "Overload", "Internal error", "No match", "Type Restricted", "<source")


def _reason(meth: str, err: Exception) -> str:
    """One line: the method, numba's first informative line and the offending source line."""
    msg = str(err)
    lines = [ln.rstrip() for ln in msg.splitlines()]
    info = [ln.strip() for ln in lines if ln.strip() and not ln.strip().startswith(_SKIP)]
    head = info[0] if info else (lines[0] if lines else type(err).__name__)
    specific = [ln.split("Error:", 1)[1].strip() for ln in lines
                if "Error:" in ln and ln.strip().split(":")[0].endswith("Error") and not ln.strip().startswith("File")]
    if head.endswith("found for signature:"):
        call = next((ln.strip()[4:] for ln in lines if ln.strip().startswith(">>>")), "")
        head = specific[0] if specific else f"no implementation of {call}"
    code = next((lines[i - 1].strip() for i, ln in enumerate(lines) if i and ln.strip() == "^"), "")
    m = re.search(r"__alsl_(?:user|m)_(\w+)", msg)
    where = m.group(1) if m else meth
    head = re.sub(r"\s+", " ", head)[:160].rstrip(".")
    return (f"{where} does not compile for the compiled engine ({head}"
            f"{' at `' + code[:80] + '`' if code else ''})")
