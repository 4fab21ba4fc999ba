"""What a user's code computes with, as one digest: a class's or function's code and everything that code reads.

`code_digest(obj)` follows, from a user plant's class, every function it reaches: the class's own methods (and its
user base classes'), and each global name their code reads, itself followed when it is the user's code (a helper
function, a class, an `@njit` helper's Python function, a module: its source file and the attributes the code
reads of it) and hashed as a value otherwise (numbers, strings, tuples, arrays by their bytes). A function's
source counts by its syntax tree (comments, blank lines and docstrings do not), its default and closure values
by value, so a constant read from an environment variable when the module was imported counts by the value it
got. Library code (the standard library, installed packages but the object's own, alsl itself) is named,
with its version, not followed. The digest is the same in every process for the same code and values (no addresses, no set order).

It is a plant's identity beside its parameters (`pipeline.config.PlantConfig.identity`) and the key of its
compiled f and g (`engine.userplant`).
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import os
import re
import sys
import sysconfig
import textwrap
import types

import numpy as np

__all__ = ["code_digest"]

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_LIBRARY_PATHS = tuple(os.path.abspath(p) + os.sep for key in ("stdlib", "platstdlib", "purelib", "platlib")
                       if (p := sysconfig.get_paths().get(key)))
_DEPTH = 40   # nested values deeper than this count by their type only


def _stable_repr(obj) -> str:
    """repr(obj) without memory addresses."""
    try:
        return _ADDRESS.sub("", repr(obj))
    except Exception:   # noqa: BLE001 - a user repr that fails: its type stands for it
        return f"<{type(obj).__qualname__}>"


def _library(modname: str | None) -> bool:
    """Whether module `modname` is library code (standard library, installed package, alsl): named, not followed."""
    if not modname:
        return True
    root = modname.partition(".")[0]
    if root in sys.stdlib_module_names or root in ("alsl_cli", "builtins"):
        return True
    file = getattr(sys.modules.get(root), "__file__", None)
    return file is None or os.path.abspath(file).startswith(_LIBRARY_PATHS)


def _version(modname: str) -> str:
    root = sys.modules.get(modname.partition(".")[0])
    return str(getattr(root, "__version__", ""))


def _syntax(source: str) -> str:
    """The syntax tree of `source` without docstrings (comments and layout are not in it), or the source itself."""
    try:
        tree = ast.parse(textwrap.dedent(source))
    except SyntaxError:   # e.g. a lambda in the middle of a line: its line as it is
        return source
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Module) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def _names(code: types.CodeType) -> set[str]:
    """The global and attribute names `code` and the code nested in it (comprehensions, inner functions) read."""
    out = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            out |= _names(const)
    return out


class _Digest:
    """A running sha256 over the values `add` is given; each function, class and module is followed once.

    `own`: the top-level package of the object digested, followed even when it is installed (a user's plants
    installed with pip are still the user's code).
    """

    def __init__(self, own: str):
        self.h = hashlib.sha256()
        self.seen: set[int] = set()
        self.own = own

    def library(self, modname: str | None) -> bool:
        """Whether `modname` is named, not followed: library code other than the digested object's own package."""
        return _library(modname) and (modname or "").partition(".")[0] != self.own

    def put(self, *parts) -> None:
        for part in parts:
            self.h.update(str(part).encode("utf-8", "surrogatepass") + b"\0")

    def add(self, obj, depth: int = 0) -> None:
        """Hash `obj`: followed if it is the user's code, by value otherwise."""
        if depth > _DEPTH:
            self.put("deep", type(obj).__qualname__)
            return
        if obj is None or isinstance(obj, bool | int | float | complex | str | bytes | np.generic):
            self.put(type(obj).__qualname__, _stable_repr(obj))
        elif isinstance(obj, np.ndarray):
            self.put("ndarray", obj.dtype.str, obj.shape)
            if obj.dtype.hasobject:
                for item in obj.ravel():
                    self.add(item, depth + 1)
            else:
                self.h.update(np.ascontiguousarray(obj).tobytes())
        elif isinstance(obj, tuple | list):
            self.put(type(obj).__qualname__, len(obj))
            for item in obj:
                self.add(item, depth + 1)
        elif isinstance(obj, dict):
            self.put("dict", len(obj))
            for key in sorted(obj, key=_stable_repr):
                self.add(key, depth + 1)
                self.add(obj[key], depth + 1)
        elif isinstance(obj, set | frozenset):
            self.put(type(obj).__qualname__, sorted(_stable_repr(v) for v in obj))
        elif isinstance(obj, staticmethod | classmethod):
            self.add(obj.__func__, depth + 1)
        elif isinstance(obj, property):
            for fn in (obj.fget, obj.fset, obj.fdel):
                self.add(fn, depth + 1)
        elif isinstance(obj, types.ModuleType):
            self._module(obj)
        elif isinstance(obj, type):
            self._class(obj, depth)
        elif inspect.isfunction(getattr(obj, "py_func", None)):   # a numba dispatcher: the Python function it compiles
            self.put("compiled")
            self._function(obj.py_func, depth)
        elif inspect.isfunction(obj):
            self._function(obj, depth)
        else:
            self.put("object", _stable_repr(obj))
            if not self.library(getattr(type(obj), "__module__", None)):
                self._class(type(obj), depth)

    def _once(self, obj, label: str) -> bool:
        """Whether `obj` is met for the first time (else a reference to it is hashed)."""
        self.put(label)
        if id(obj) in self.seen:
            self.put("again")
            return False
        self.seen.add(id(obj))
        return True

    def _module(self, mod: types.ModuleType) -> None:
        name = mod.__name__
        if not self._once(mod, f"module {name}"):
            return
        if self.library(name):
            self.put(_version(name))
            return
        try:
            self.put(_syntax(inspect.getsource(mod)))
        except (OSError, TypeError):
            self.put("no source")

    def _class(self, cls: type, depth: int) -> None:
        if not self._once(cls, f"class {cls.__module__}:{cls.__qualname__}"):
            return
        if self.library(cls.__module__):
            self.put(_version(cls.__module__))
            return
        try:
            self.put(_syntax(inspect.getsource(cls)))
        except (OSError, TypeError):
            self.put("no source")
        for base in cls.__bases__:
            self.add(base, depth + 1)
        for key in sorted(vars(cls)):
            # not the code: what Python derives from it, and caches written on the class by use (copy.copy of an
            # instance writes __slotnames__, so a digest taken after a run would differ from one taken before)
            if key in ("__dict__", "__weakref__", "__doc__", "__module__", "__dataclass_fields__",
                       "__dataclass_params__", "__match_args__", "__annotations__", "__hash__", "__slotnames__"):
                continue
            self.put(key)
            self.add(vars(cls)[key], depth + 1)

    def _function(self, fn: types.FunctionType, depth: int) -> None:
        if not self._once(fn, f"function {fn.__module__}:{fn.__qualname__}"):
            return
        if self.library(fn.__module__):
            self.put(_version(fn.__module__ or ""))
            return
        code = fn.__code__
        try:
            self.put(_syntax(inspect.getsource(fn)))
        except (OSError, TypeError):   # generated code (a dataclass's __init__): its bytecode and constants
            self.put(code.co_code.hex(), _stable_repr(code.co_consts), code.co_names)
        self.add(fn.__defaults__, depth + 1)
        self.add(fn.__kwdefaults__, depth + 1)
        for name, cell in zip(code.co_freevars, fn.__closure__ or (), strict=False):
            self.put("closure", name)
            try:
                self.add(cell.cell_contents, depth + 1)
            except ValueError:   # an empty cell
                self.put("empty")
        names = _names(code)
        for name in sorted(names):
            if name not in fn.__globals__:
                continue
            value = fn.__globals__[name]
            self.put("global", name)
            self.add(value, depth + 1)
            if isinstance(value, types.ModuleType) and not self.library(value.__name__):
                # what the code reads of the user's module (mod.K): its values, as the code sees them now
                for attr in sorted(names & set(vars(value))):
                    self.put("attribute", name, attr)
                    self.add(getattr(value, attr), depth + 1)


def code_digest(obj) -> str:
    """sha256 (hex) of `obj`'s code and of everything it reads (see the module docstring).

    Parameters
    ----------
    obj : type or function
        A user plant's class, typically.

    Returns
    -------
    str
        64 hex digits; equal in every process for the same code and values.
    """
    own = (getattr(obj, "__module__", None) or "").partition(".")[0]
    d = _Digest("" if own == "alsl_cli" else own)
    d.add(obj)
    return d.h.hexdigest()
