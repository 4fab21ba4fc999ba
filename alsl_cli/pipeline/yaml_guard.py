"""Every YAML alsl reads, looked at before it is loaded.

The config search path's files are checked before Hydra composes any of them, and every other YAML file or text
(a sweep job's ``.hydra/`` records, the config an artifact stored) is read through :func:`load_file` and
:func:`load_text`.

Hydra loads YAML with PyYAML, which expands aliases: a file of a few hundred bytes whose anchors each repeat the
one before nine times (a "billion laughs" file) grows ninefold per level, and OmegaConf needs minutes and
gigabytes to build the result. So before a stage or `check-config` composes a config, :func:`check_search_path`
refuses (a :class:`~alsl_cli.pipeline.errors.ConfigError`, exit 2, naming the file and the limit) any YAML file under the
user's search path (``hydra.searchpath=[file://...]``, ``--config-dir``, ``--config-path``) and under alsl's own
``conf/`` that

* is larger than :data:`MAX_BYTES`, or is not a regular file, or
* whose aliases would add more than :data:`MAX_ALIAS_NODES` nodes when expanded, or
* whose sequences and mappings nest deeper than :data:`MAX_DEPTH` (loading recurses once per level).

The expanded size is counted from :func:`yaml.parse` events, which do not expand aliases: each anchored node's
expanded size is recorded when it ends and an alias adds the size of its anchor, so the count takes time linear
in the file, however large the expansion. A search-path file that does not parse is left to Hydra, which names
the problem. :func:`load_file` and :func:`load_text` apply the same limits and load what passes; whatever they
refuse (or cannot read, or is not YAML) is an :class:`~alsl_cli.pipeline.errors.ArtifactError` naming the file
(exit 3), so a hostile ``.hydra/config.yaml`` in a folder given to ``report compare=`` is listed as excluded in
bounded time instead of expanding for minutes.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from alsl_cli.pipeline.errors import AlslError, ArtifactError, ConfigError
from alsl_cli.pipeline.fs_errors import Unreadable, read_regular, reason

__all__ = ["MAX_BYTES", "MAX_ALIAS_NODES", "MAX_DEPTH", "MAX_ENTRIES", "search_dirs", "expanded_nodes", "check_file",
           "check_search_path", "load_file", "load_text"]

MAX_BYTES = 1 << 20            # 1 MiB: alsl's own configs are a few kB
MAX_ALIAS_NODES = 20_000       # nodes alias expansion may add to a file (nine-fold nesting passes it at 4 levels)
MAX_DEPTH = 64                 # nesting of sequences and mappings (alsl's configs and Hydra's records: under 10)
MAX_ENTRIES = 20_000           # files and folders looked at under one search-path folder
_SUFFIXES = (".yaml", ".yml")
_FLAG_DIRS = ("--config-dir", "-cd", "--config-path", "-cp")
_COMMANDS = Path(__file__).resolve().parents[1] / "cli" / "commands"   # a relative --config-path is relative to the @hydra.main file
_SEARCHPATH_KEYS = ("hydra.searchpath", "+hydra.searchpath", "++hydra.searchpath")

try:  # libyaml's parser when PyYAML has it (about ten times faster), else the pure-Python one
    _LOADER = yaml.CSafeLoader
except AttributeError:  # pragma: no cover - depends on how PyYAML was built
    _LOADER = yaml.SafeLoader


def _searchpath_values(override: str) -> list[str]:
    """The entries of one ``hydra.searchpath=...`` override (a list, or one value); none if it does not parse."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        (parsed,) = OverridesParser.create().parse_overrides([override])
        value = parsed.value()
    except Exception:  # Hydra reports a malformed override itself, with its own message
        return []
    if isinstance(value, str):
        return [value]
    return [v for v in value if isinstance(v, str)] if isinstance(value, list) else []


def _as_dir(entry: str) -> Path | None:
    """A search-path entry's folder.

    ``file://<path>`` (absolute or relative to the working folder); None for ``pkg://`` entries (installed
    packages) and anything else.
    """
    if entry.startswith("file://"):
        return Path(entry[len("file://"):] or ".")
    return None


def search_dirs(args: Sequence[str]) -> list[Path]:
    """The folders a stage's arguments add to Hydra's config search path, in order, each once.

    ``hydra.searchpath=[file://a,file://b]`` (also with ``+``/``++``; relative ones: to the working folder),
    ``--config-dir``/``-cd`` (relative: to the working folder) and ``--config-path``/``-cp`` (relative: to
    ``alsl_cli/commands/``, as Hydra reads it), as ``--flag value`` or ``--flag=value``.
    """
    dirs: list[Path] = []
    args = list(args)
    for i, arg in enumerate(args):
        key, sep, value = arg.partition("=")
        if key in _SEARCHPATH_KEYS and sep:
            dirs += [d for d in map(_as_dir, _searchpath_values(arg)) if d is not None]
            continue
        if arg in _FLAG_DIRS and i + 1 < len(args):
            flag, folder = arg, Path(args[i + 1])
        elif key in _FLAG_DIRS and sep:
            flag, folder = key, Path(value)
        else:
            continue
        dirs.append(_COMMANDS / folder if flag in ("--config-path", "-cp") and not folder.is_absolute() else folder)
    return list(dict.fromkeys(dirs))


def expanded_nodes(events: Iterable[yaml.Event]) -> tuple[int, int, int]:
    """(nodes as written, nodes once every alias is expanded, deepest nesting) of a YAML event stream, all documents.

    A scalar is one node, a sequence or mapping one plus its children; an alias counts as one node as written
    and as the expanded size of its anchor (recorded when the anchored node ended) once expanded. An alias of
    an unknown anchor counts as one (PyYAML refuses it when it composes the file). The nesting is the most
    sequences and mappings open at once.
    """
    sizes: dict[str, int] = {}
    stack: list[list] = []   # per open collection: [anchor, written, expanded]
    written = expanded = deepest = 0

    def add(anchor: str | None, w: int, e: int) -> None:
        nonlocal written, expanded
        if anchor is not None:
            sizes[anchor] = e
        if stack:
            stack[-1][1] += w
            stack[-1][2] += e
        else:
            written += w
            expanded += e

    for event in events:
        if isinstance(event, yaml.ScalarEvent):
            add(event.anchor, 1, 1)
        elif isinstance(event, yaml.AliasEvent):
            add(None, 1, sizes.get(event.anchor, 1))
        elif isinstance(event, yaml.SequenceStartEvent | yaml.MappingStartEvent):
            stack.append([event.anchor, 1, 1])
            deepest = max(deepest, len(stack))
        elif isinstance(event, yaml.SequenceEndEvent | yaml.MappingEndEvent):
            anchor, w, e = stack.pop()
            add(anchor, w, e)
    return written, expanded, deepest


def _refusal(written: int, expanded: int, deepest: int) -> str | None:
    """Why YAML of these sizes (:func:`expanded_nodes`) must not be loaded, or None."""
    if expanded - written > MAX_ALIAS_NODES:
        return (f"its YAML aliases expand {written} nodes to {expanded}, more than {MAX_ALIAS_NODES} nodes added by "
                "aliases (the limit; an alias bomb?)")
    if deepest > MAX_DEPTH:
        return f"its YAML nests {deepest} levels deep, more than {MAX_DEPTH} (the limit)"
    return None


def check_file(path: Path) -> None:
    """Refuse a YAML file of the search path that is too large, not a regular file, an alias bomb or too deep.

    Raises a :class:`ConfigError` naming ``path`` and the limit if it is too large, not a regular file, its
    aliases expand past :data:`MAX_ALIAS_NODES` added nodes or it nests deeper than :data:`MAX_DEPTH`.
    """
    try:
        data = read_regular(path, MAX_BYTES)
    except Unreadable as err:
        raise ConfigError(f"config file {path} is {err} for a YAML file of the config search path; refused "
                          "before Hydra reads it") from None
    except OSError:
        return   # a dangling link or a file that vanished: Hydra never loads it, or reports it itself
    try:
        why = _refusal(*expanded_nodes(yaml.parse(data, Loader=_LOADER)))
    except (OSError, yaml.YAMLError, ValueError):
        return   # unreadable or not YAML: Hydra names the problem when (if) it loads the file
    if why is not None:
        raise ConfigError(f"config file {path}: {why}; refused before Hydra loads it")


def load_text(text: str, where: str, error: type[AlslError] = ArtifactError,
              max_bytes: int | None = MAX_BYTES) -> Any:
    """The YAML document ``text`` (what :func:`yaml.safe_load` returns), loaded once it is within the limits.

    Parameters
    ----------
    text : str
        The YAML text, e.g. the config an artifact stored.
    where : str
        What it is, for the message (a path, ``<file>: its stored config``).
    error : type
        The error to raise: ArtifactError (exit 3, the default) or ConfigError (exit 2).
    max_bytes : int or None
        The longest text loaded; None for the config a stage composed itself (validated, and already in memory:
        its aliases and nesting are still checked).

    Raises
    ------
    alsl_cli.pipeline.errors.AlslError
        Of type ``error``, naming ``where``: longer than ``max_bytes``, aliases or nesting past the limits,
        or not YAML.
    """
    if max_bytes is not None and len(text) > max_bytes:
        raise error(f"{where}: {len(text)} characters of YAML, over the limit of {max_bytes}; refused before it is "
                    "loaded")
    try:
        why = _refusal(*expanded_nodes(yaml.parse(text, Loader=_LOADER)))
        if why is None:
            return yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as exc:
        raise error(f"{where}: not YAML ({' '.join(str(exc).split())})") from None
    raise error(f"{where}: {why}; refused before it is loaded")


def load_file(path: str | Path, error: type[AlslError] = ArtifactError) -> Any:
    """The YAML document of the file ``path``, read as :func:`load_text` reads text.

    The file is looked at before it is read: a file that is not a regular one (a device, a pipe: reading it
    might never end) or larger than :data:`MAX_BYTES` is refused unread.

    Raises
    ------
    alsl_cli.pipeline.errors.AlslError
        Of type ``error`` (ArtifactError by default), naming ``path``: missing or unreadable, not a regular file,
        too large, not UTF-8, or refused by :func:`load_text`.
    """
    path = Path(path)
    try:
        data = read_regular(path, MAX_BYTES)
    except Unreadable as err:
        raise error(f"{path} is {err} for a YAML file; refused unread") from None
    except OSError as err:
        raise error(f"cannot read {path}: {reason(err, path)}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    return load_text(text, str(path), error)


def _yaml_files(folder: Path) -> Iterator[Path]:
    """Every *.yaml / *.yml under ``folder`` (links to folders not followed); a ConfigError past MAX_ENTRIES."""
    seen = 0
    for root, dirs, files in os.walk(folder):
        seen += len(dirs) + len(files)
        if seen > MAX_ENTRIES:
            raise ConfigError(f"config search path {folder} holds more than {MAX_ENTRIES} files and folders; "
                              "point hydra.searchpath (or --config-dir) at the folder of your config files")
        dirs.sort()
        for name in sorted(files):
            if name.endswith(_SUFFIXES):
                yield Path(root) / name


def _refuse_shadow(path: Path, folder: Path, own: Path | str | None) -> None:
    """Refuse a user's file with the path of one of alsl's own configs (ConfigError naming both).

    Such a file (e.g. scenario/uav3.yaml) would be silently ignored: Hydra finds alsl's first.
    """
    if own is None or folder == Path(own):
        return
    mine = Path(own) / path.relative_to(folder)
    if mine.is_file():
        rel = path.relative_to(folder).with_suffix("")
        raise ConfigError(f"config search path: {path} has the name of alsl's own {mine}, which Hydra would use "
                          f"instead (yours would be ignored): give yours another name, e.g. {rel.parent}/my_{rel.name}")


def check_search_path(args: Sequence[str], own: Path | str | None = None) -> None:
    """Check every YAML file on the search path with :func:`check_file`.

    The folders ``args`` add to the search path (see :func:`search_dirs`), and ``own`` (alsl's conf/, trusted
    but cheap to check).

    Raises
    ------
    alsl_cli.pipeline.errors.ConfigError
        Naming the first file refused and the limit it is over.
    """
    folders = ([Path(own)] if own is not None else []) + search_dirs(args)
    for folder in dict.fromkeys(folders):
        if folder.is_file() and folder.name.endswith(_SUFFIXES):
            check_file(folder)
        elif folder.is_dir():
            for path in _yaml_files(folder):
                check_file(path)
                _refuse_shadow(path, folder, own)
        elif not folder.exists():   # Hydra would only warn, then look for the config elsewhere
            raise ConfigError(f"config search path: {folder} does not exist (a hydra.searchpath file:// entry or "
                              "--config-dir names a folder that is not there)")
