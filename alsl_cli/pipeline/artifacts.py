"""Versioned HDF5 artifacts: how pipeline stages hand data to one another.

Every artifact (``task.h5`` from offline training, ``bank.h5``, ``run.h5``) is one HDF5
file whose root carries the schema name and version, the provenance of the run that
wrote it, and a ``complete`` flag written last. Writers build the file under a temporary
name in the target folder and ``os.replace`` it into place, so a reader sees either the
old file or the whole new one, never a half-written file. Readers check schema, version,
completeness, required datasets and finiteness, and fail with one-line
:class:`~alsl_cli.pipeline.errors.ArtifactError` messages that name the file.

One subject, about 1,000 lines: the file format and everything that keeps it trustworthy (its seal, atomic
writes, the one-writer lock, provenance, the readers' checks, ``alsl inspect``). The names inside the files are
:mod:`alsl_cli.pipeline.names`'.

Layout
------
bytes 0-511
    The seal, an HDF5 user block: ``alsl-artifact sha256:<hex>`` of the rest of the file, written after the
    HDF5 part is closed. Readers verify it before libhdf5 parses anything (libhdf5 can loop forever on damaged
    metadata); files of schema 1.0 have no seal and are read as before.
``/``
    Attributes ``alsl_schema``, ``alsl_schema_version``, the provenance fields
    (``alsl_version``, ``git_sha``, ``git_dirty``, ``created_utc``, and ``packages``,
    ``overrides``, ``inputs`` as JSON text), user attributes, then ``complete``.
``/provenance/config``
    The resolved configuration as a UTF-8 string dataset (attributes are limited to
    64 KiB on old libhdf5, configs can be larger).
``/provenance/summary``
    A run's: the JSON text of the ``summary.json`` written beside it, without its ``run_sha256`` (the
    readers check the summary against it).
everything else
    The stage's datasets, at the slash paths given to :func:`write_artifact`.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.metadata
import importlib.util
import io
import json
import math
import os
import re
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from alsl_cli import __version__
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.names import (
    ALLOW_NONFINITE,
    BANK_SCHEMA,
    JOB_MARKER,
    LOCK_FILE,
    RUN_FILE,
    RUN_SCHEMA,
    STATUS,
    SUMMARY_FILE,
    TASK_SCHEMA,
    Bank,
    Run,
    Task,
)

if TYPE_CHECKING:  # h5py is imported where a file is read or written: a CLI start-up needs none
    import h5py

__all__ = [
    "JOB_MARKER",
    "LOCK_FILE",
    "folder_lock",
    "fsync_path",
    "partial_name",
    "UNFINISHED",
    "RUN_FILE",
    "SUMMARY_FILE",
    "SCHEMA_VERSIONS",
    "RUN_REQUIRED",
    "TASK_REQUIRED",
    "TASK_REPORT_REQUIRED",
    "BANK_REQUIRED",
    "Provenance",
    "collect_provenance",
    "sha256_file",
    "write_artifact",
    "artifact_bytes",
    "write_sealed",
    "seal",
    "atomic_path",
    "write_text_atomic",
    "Artifact",
    "read_artifact",
    "reading",
    "data_digest",
    "is_temporary",
    "TEMPORARY_NOTE",
    "describe",
    "parse_json",
    "JSON_DEPTH",
    "MAX_EXPANSION",
]

# 1.1: the file is sealed (the SHA-256 of its HDF5 part in a 512-byte user block); 1.0 files read as before.
SCHEMA_VERSIONS: dict[str, str] = {TASK_SCHEMA: "1.1.0", BANK_SCHEMA: "1.1.0", RUN_SCHEMA: "1.1.0"}

# What the readers require of each schema (dataset: shape, None an axis of any length), passed to read_artifact:
# the run's time series (the report), a task's critic (the bank) and its training record (its report), the bank's
# basis (an online run).
RUN_REQUIRED: Mapping[str, tuple[int | None, ...]] = MappingProxyType({
    # states and inputs of any plant: n and m columns (the planar position first; rundata checks the widths)
    Run.T: (None,), Run.X: (None, None), Run.X_D: (None, None), Run.E: (None, None), Run.U: (None, None),
    Run.E_HJB: (None,),
    Run.BARRIER: (None, None), Run.CLEARANCE: (None, None), Run.CRITIC_T: (None,), Run.CRITIC_WEIGHTS: (None, None),
})
TASK_REQUIRED: Mapping[str, tuple[int | None, ...]] = MappingProxyType({
    Task.CRITIC_WEIGHTS: (None,), Task.CRITIC_SAMPLES: (None, None), Task.CRITIC_EXPONENTS: (None, None),
    Task.PROBE_STATES: (None, None),
})
TASK_REPORT_REQUIRED: Mapping[str, tuple[int | None, ...]] = MappingProxyType({
    Task.CRITIC_WEIGHTS: (None,), Task.CRITIC_INIT: (None,), Task.RESIDUAL: (None,),
})
BANK_REQUIRED: Mapping[str, tuple[int | None, ...]] = MappingProxyType({Bank.EXPONENTS: (None, None)})

# The seal: HDF5 leaves the file's first bytes (its "user block") to the application. libhdf5 can loop forever on
# damaged metadata, so a reader verifies the checksum of the HDF5 part before libhdf5 parses a byte of it.
_USERBLOCK = 512
_SEAL = b"alsl-artifact sha256:"
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"

# Distributions whose versions decide whether a result can be reproduced.
_PACKAGES = ("numpy", "scipy", "h5py", "hydra-core", "omegaconf", "pydantic", "typer", "rich", "matplotlib")
_OPTIONAL_PACKAGES = ("numba",)

# Folder whose git state describes the code that wrote an artifact (the repository root).
_REPO_ROOT = Path(__file__).resolve().parents[2]

_CONFIG_PATH = "provenance/config"
# the record of the summary written beside the artifact (a run's), against which a reader checks that summary
_SUMMARY_PATH = "provenance/summary"
_RESERVED_GROUP = "provenance"
# the provenance attributes held as JSON text, and what each parses to (of text items)
_JSON_TYPES: Mapping[str, type] = MappingProxyType({"packages": dict, "overrides": list, "inputs": dict})
_JSON_ATTRS = tuple(_JSON_TYPES)
_PROVENANCE_ATTRS = ("alsl_version", "git_sha", "git_dirty", "created_utc", *_JSON_ATTRS)
_RESERVED_ROOT_ATTRS = frozenset({"alsl_schema", "alsl_schema_version", "complete", *_PROVENANCE_ATTRS})
_NO_REQUIREMENTS: Mapping[str, tuple[int | None, ...] | None] = MappingProxyType({})

# What a reader takes from a file before it reads a byte of its data. Every dataset alsl writes is contiguous
# (create_dataset without chunks or filters) and every attribute is stored in its object header, so their bytes
# lie inside the file: declared sizes above the file's own are a hostile file's, refused before h5py allocates
# them (a contiguous dataset never written reads as fill values of any declared size). A chunked dataset
# (alsl writes none; a user's h5repack could) may expand: MAX_EXPANSION times the file, more than gzip reaches
# on the float time series artifacts hold, bounds what every dataset together may unpack to.
MAX_EXPANSION = 100
# The deepest JSON alsl writes is a summary's config (config.scenario.obstacles[i].motion.waypoints[j]: about
# 8 levels); JSON nested deeper is refused before json parses it (which recurses, and fails with RecursionError
# past about a thousand levels).
JSON_DEPTH = 64
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"')


@dataclass(frozen=True)
class Provenance:
    """Where an artifact came from: code, environment, configuration and inputs.

    Attributes
    ----------
    alsl_version : str
        Version of the ``alsl`` package that wrote the artifact.
    git_sha : str
        Commit of the repository holding ``alsl_cli``, or ``"unknown"``.
    git_dirty : bool
        Whether that working tree had uncommitted changes.
    created_utc : str
        ISO-8601 UTC time of collection.
    packages : dict of str to str
        Distribution name to version (``"missing"`` if not installed).
    overrides : list of str
        Hydra overrides of the run.
    config_yaml : str
        The resolved configuration as YAML text.
    inputs : dict of str to str
        Absolute path of each input artifact to its SHA-256 hex digest.
    """

    alsl_version: str
    git_sha: str
    git_dirty: bool
    created_utc: str
    packages: dict[str, str]
    overrides: list[str]
    config_yaml: str
    inputs: dict[str, str]


def sha256_file(path: str | Path) -> str:
    """Return the SHA-256 hex digest of a file's bytes.

    Parameters
    ----------
    path : str or Path
        File to hash.

    Returns
    -------
    str
        64 lowercase hex characters.

    Raises
    ------
    ArtifactError
        If the file cannot be read.
    """
    try:
        with open(path, "rb") as fh:
            return hashlib.file_digest(fh, "sha256").hexdigest()
    except OSError as exc:
        raise ArtifactError(f"cannot hash {path}: {exc.strerror or exc}") from exc


def _git(*args: str) -> str | None:
    """Run git in the repository root; ``None`` if git is absent or this is not a repository."""
    try:
        done = subprocess.run(
            ["git", *args], cwd=_REPO_ROOT, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout


def _package_versions() -> dict[str, str]:
    """Versions of the packages that matter for reproduction."""
    names = list(_PACKAGES)
    names += [name for name in _OPTIONAL_PACKAGES if importlib.util.find_spec(name) is not None]
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "missing"
    return versions


def collect_provenance(
    overrides: Sequence[str], config_yaml: str, inputs: Sequence[Artifact | str | Path] = ()
) -> Provenance:
    """Gather the provenance of the current run.

    Parameters
    ----------
    overrides : sequence of str
        Hydra overrides of the run.
    config_yaml : str
        The resolved configuration as YAML text.
    inputs : sequence of Artifact, str or Path, optional
        Input artifacts: an :class:`Artifact` carries the SHA-256 of the bytes the stage read (what it used, even
        if the file changed since); a path is hashed now.

    Returns
    -------
    Provenance
        Git state is ``"unknown"``/``False`` when git is unavailable or the package is not
        in a repository; input keys are absolute paths.

    Raises
    ------
    ArtifactError
        If an input file cannot be read.
    """
    head = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain") if head is not None else None
    return Provenance(
        alsl_version=__version__,
        git_sha=head.strip() if head else "unknown",
        git_dirty=bool(status and status.strip()),
        created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        packages=_package_versions(),
        overrides=list(overrides),
        config_yaml=config_yaml,
        inputs=dict(_input_digest(p) for p in inputs),
    )


def _input_digest(item: Artifact | str | Path) -> tuple[str, str]:
    """(absolute path, SHA-256) of an input: an Artifact's own digest of the bytes read, or the file's now."""
    if isinstance(item, Artifact):
        return str(item.path.resolve()), item.sha256
    return str(Path(item).resolve()), sha256_file(item)


def _norm(path: str) -> str:
    """Normalise an object path to ``a/b/c`` ("" for the root), rejecting ``.``/``..``/empty parts."""
    parts = path.strip("/").split("/")
    if parts == [""]:
        return ""
    if any(part in ("", ".", "..") for part in parts):
        raise ArtifactError(f"invalid object path {path!r}")
    return "/".join(parts)


def _is_reserved(path: str) -> bool:
    return path == _RESERVED_GROUP or path.startswith(_RESERVED_GROUP + "/")


def _write_dataset(f: h5py.File, path: str, value: Any) -> None:
    """Store one value: text as UTF-8 strings, everything else as a numeric array."""
    import h5py

    if isinstance(value, str):
        f.create_dataset(path, data=value, dtype=h5py.string_dtype())
        return
    if isinstance(value, Sequence) and any(isinstance(v, str) for v in value):
        if not all(isinstance(v, str) for v in value):
            raise ArtifactError(f"dataset {path!r} mixes strings and non-strings")
        f.create_dataset(path, data=np.array(value, dtype=object), dtype=h5py.string_dtype())
        return
    array = np.asarray(value)
    if array.dtype.kind == "U":
        f.create_dataset(path, data=array.astype(object), dtype=h5py.string_dtype())
    elif array.dtype.kind in "biufc":
        f.create_dataset(path, data=array)
    else:
        raise ArtifactError(f"dataset {path!r} has unsupported dtype {array.dtype}")


def _attr_value(owner: str, name: str, value: Any) -> Any:
    """Convert an attribute value to something h5py stores faithfully."""
    import h5py

    if isinstance(value, str | bool | int | float | np.generic):
        return value
    if isinstance(value, Sequence | np.ndarray):
        if isinstance(value, Sequence) and all(isinstance(v, str) for v in value):
            # Lists of text (and empty lists, which carry no dtype) become string arrays.
            return np.array(value, dtype=object).astype(h5py.string_dtype())
        array = np.asarray(value)
        if array.dtype.kind == "U":
            return array.astype(object).astype(h5py.string_dtype())
        if array.dtype.kind in "biufc":
            return array
    raise ArtifactError(f"attribute {name!r} on {owner!r} has unsupported type {type(value).__name__}")


def _write_contents(
    f: h5py.File,
    schema: str,
    datasets: Mapping[str, Any],
    attrs: Mapping[str, Mapping[str, Any]],
    provenance: Provenance,
    summary: str | None,
) -> None:
    """Fill an open file; ``complete`` is the very last thing written."""
    import h5py

    for key, value in datasets.items():
        path = _norm(key)
        if not path or _is_reserved(path):
            raise ArtifactError(f"dataset path {key!r} is reserved")
        _write_dataset(f, path, value)
    f.create_dataset(_CONFIG_PATH, data=provenance.config_yaml, dtype=h5py.string_dtype())
    if summary is not None:
        f.create_dataset(_SUMMARY_PATH, data=summary, dtype=h5py.string_dtype())

    root_attrs: dict[str, Any] = {}
    for key, values in attrs.items():
        path = _norm(key)
        if not path:
            clash = _RESERVED_ROOT_ATTRS.intersection(values)
            if clash:
                raise ArtifactError(f"root attributes {sorted(clash)} are reserved")
            root_attrs.update(values)
            continue
        if _is_reserved(path):
            raise ArtifactError(f"attribute path {key!r} is reserved")
        obj = f[path] if path in f else f.create_group(path)
        for name, value in values.items():
            obj.attrs[name] = _attr_value(path, name, value)

    f.attrs["alsl_schema"] = schema
    f.attrs["alsl_schema_version"] = SCHEMA_VERSIONS[schema]
    f.attrs["alsl_version"] = provenance.alsl_version
    f.attrs["git_sha"] = provenance.git_sha
    f.attrs["git_dirty"] = bool(provenance.git_dirty)
    f.attrs["created_utc"] = provenance.created_utc
    f.attrs["packages"] = json.dumps(provenance.packages, sort_keys=True)
    f.attrs["overrides"] = json.dumps(list(provenance.overrides))
    f.attrs["inputs"] = json.dumps(provenance.inputs, sort_keys=True)
    for name, value in root_attrs.items():
        f.attrs[name] = _attr_value("/", name, value)
    f.attrs["complete"] = True


def _current_umask() -> int:
    # os.umask can only be read by setting it; restore it at once.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fsync_path(path: str | Path) -> None:
    """Flush a file's or a folder's entries to disk (makes a rename durable).

    Some file systems cannot fsync folders, which is harmless.
    """
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_artifact(
    path: str | Path,
    schema: str,
    datasets: Mapping[str, np.ndarray | str | Sequence],
    attrs: Mapping[str, Mapping[str, Any]] | None,
    provenance: Provenance,
    summary: str | None = None,
) -> Path:
    """Write an artifact atomically.

    Parameters
    ----------
    path : str or Path
        Target file; parent folders are created. An existing file is replaced only once
        the new one is complete and on disk.
    schema : str
        A key of :data:`SCHEMA_VERSIONS`.
    datasets : mapping of str to array, str or sequence
        Slash paths (``"critic/weights"``) to values. Numeric arrays are stored as they
        are, a ``str`` as a UTF-8 string dataset, a sequence of ``str`` as a string array.
        Paths under ``provenance/`` are reserved.
    attrs : mapping of str to mapping, or None
        Object path (``"/"`` for the root, or a group/dataset path; missing groups are
        created) to attributes: str, int, float, bool, numpy arrays or lists of str.
        An ``allow_nonfinite=True`` attribute exempts a dataset or group from the
        finiteness check of :func:`read_artifact`.
    provenance : Provenance
        Stored as root attributes, with the config text at ``provenance/config``.
    summary : str, optional
        The JSON text of the summary written beside the artifact, stored at ``provenance/summary``
        (:func:`alsl_cli.pipeline.summary.summary_record`).

    Returns
    -------
    Path
        The target path.

    Raises
    ------
    ArtifactError
        For an unknown schema, reserved or invalid paths, or unsupported values. On any
        failure the temporary file is removed and the target is left untouched.
    """
    if schema not in SCHEMA_VERSIONS:
        raise ArtifactError(f"unknown schema {schema!r}; known: {', '.join(sorted(SCHEMA_VERSIONS))}")
    write_sealed(path, artifact_bytes(schema, datasets, attrs, provenance, summary))
    return Path(path)


def artifact_bytes(
    schema: str,
    datasets: Mapping[str, np.ndarray | str | Sequence],
    attrs: Mapping[str, Mapping[str, Any]] | None,
    provenance: Provenance,
    summary: str | None = None,
) -> bytes:
    """The sealed bytes of an artifact, built in memory (see :func:`write_artifact` for the arguments).

    libhdf5 never writes to disk: on a full disk it failed mid-flush and crashed the process (SIGSEGV); plain
    writes of these bytes fail with one OSError instead.
    """
    import h5py

    buffer = io.BytesIO()
    with h5py.File(buffer, "w", track_order=True, userblock_size=_USERBLOCK) as f:
        _write_contents(f, schema, datasets, attrs or {}, provenance, summary)
    data = bytearray(buffer.getbuffer())
    data[:_USERBLOCK] = _seal_block(hashlib.sha256(memoryview(data)[_USERBLOCK:]).hexdigest())
    return bytes(data)


def write_sealed(path: str | Path, data: bytes) -> Path:
    """Write the bytes of an artifact atomically (temporary file, fsync, os.replace)."""
    with atomic_path(path) as tmp_name, open(tmp_name, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(path)


def _seal_block(digest: str) -> bytes:
    return (_SEAL + digest.encode() + b"\n").ljust(_USERBLOCK, b"\0")


def seal(file: str | Path) -> None:
    """Write the SHA-256 of the HDF5 part into the user block, then fsync (write_artifact does it last).

    Call it after editing an artifact outside alsl (h5py "r+") to vouch for the edited bytes; until then readers
    refuse the file as damaged.
    """
    with open(file, "r+b") as fh:
        fh.seek(_USERBLOCK)
        digest = hashlib.file_digest(fh, "sha256").hexdigest()
        fh.seek(0)
        fh.write(_seal_block(digest))
        fh.flush()
        os.fsync(fh.fileno())


def _check_seal(file: Path, data: bytes) -> bool:
    """Whether the file's bytes `data` are sealed and intact (False: no seal, written by schema 1.0).

    Raises ArtifactError if the content does not match its seal (truncated or overwritten on disk) or the seal
    itself is damaged.
    """
    head, magic = data[:_USERBLOCK], data[_USERBLOCK:_USERBLOCK + len(_HDF5_MAGIC)]
    if head.startswith(_SEAL):
        expected = head[len(_SEAL):len(_SEAL) + 64].decode("ascii", "replace")
        if hashlib.sha256(memoryview(data)[_USERBLOCK:]).hexdigest() != expected:
            raise ArtifactError(f"{file} is damaged: its bytes do not match the checksum written with it "
                                "(truncated, overwritten on disk, or edited outside alsl without "
                                "artifacts.seal)")
        return True
    if magic == _HDF5_MAGIC and not head.startswith(_HDF5_MAGIC):
        raise ArtifactError(f"{file} is damaged: an HDF5 file whose alsl seal (its first {_USERBLOCK} bytes) is "
                            "overwritten")
    return False


# The temporary files of atomic_path: `.<target name>.<random>.tmp` beside the target.
TEMPORARY_NOTE = ("the temporary file of a write that did not finish (a killed writer leaves it); alsl never "
                  "reads it, and it is safe to delete once no alsl process writes into this folder")


def is_temporary(path: str | Path) -> bool:
    """True for the temporary name atomic_path writes under (readers never take it for an artifact)."""
    name = Path(path).name
    return name.startswith(".") and name.endswith(".tmp")


@contextlib.contextmanager
def atomic_path(target: str | Path):
    """Yield a temporary file name beside `target` that replaces it on success (os.replace).

    On any failure it is removed and `target` is left untouched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        # mkstemp creates the file 0600; give it the mode a plain open() would.
        os.chmod(tmp_name, 0o666 & ~_current_umask())
        yield tmp_name
        os.replace(tmp_name, target)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp_name)
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename is None:
            # a write into the temporary file (e.g. a full disk) names no file: name the target
            raise OSError(exc.errno, exc.strerror, str(target)) from exc
        raise
    fsync_path(target.parent)


@contextlib.contextmanager
def folder_lock(folder: str | Path):
    """Hold the one-writer lock of `folder` (its LOCK_FILE, created if need be) for the block.

    A second process that asks for it while it is held gets an ArtifactError at once, naming the folder and the
    holder's pid; a writer that crashed holds nothing (flock locks die with their process), so no lock is left
    stuck. The lock file stays in a folder that holds anything else: removing it would let two writers lock two
    different files. A folder this lock created that holds nothing but the lock at the end (the stage refused
    before writing) is removed, with the parents it created, while the lock is held; a writer that locked the
    removed file sees it is no longer the folder's and locks again.

    Raises
    ------
    ArtifactError
        If another process holds the lock.
    OSError
        If the folder or the lock file cannot be created.
    """
    folder = Path(folder)
    created = [p for p in (folder, *folder.parents) if not p.exists()]   # deepest first
    lock = folder / LOCK_FILE
    for _ in range(100):   # another writer removing its empty folder between our open and flock: lock again
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise ArtifactError(f"{folder} is being written by another alsl process (pid {holder}); wait for it "
                                "to finish or give this run another name") from None
        try:
            if os.stat(lock).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    else:
        raise ArtifactError(f"{folder}: its lock file {LOCK_FILE} keeps being removed by another process")
    try:
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as exc:   # e.g. a full disk: say which file
            raise OSError(exc.errno, exc.strerror, str(lock)) from exc
        yield folder
    finally:
        try:
            if created and [p.name for p in folder.iterdir()] == [LOCK_FILE]:
                lock.unlink()
                for empty in created:
                    empty.rmdir()   # an OSError (not empty: another writer's) ends the clean-up
        except OSError:
            pass
        os.close(fd)


# The statuses of a run or training that stopped early (saved and marked, never silently).
UNFINISHED = ("interrupted", "diverged")


def partial_name(target: str | Path, status: str) -> Path:
    """Where an unfinished artifact of `status` goes when a complete one holds `target`'s name.

    Beside it, ``<stem>.<status><suffix>`` (run.h5 -> run.interrupted.h5), so the complete one is never
    replaced.
    """
    target = Path(target)
    return target.with_name(f"{target.stem}.{status}{target.suffix}")


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file atomically (temporary file, fsync, os.replace), e.g. summary.json."""
    with atomic_path(path) as tmp_name, open(tmp_name, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(path)


@dataclass(frozen=True)
class Artifact:
    """An artifact loaded fully into memory.

    Attributes
    ----------
    path : Path
        File it was read from.
    schema : str
        ``alsl_schema`` of the file.
    version : str
        ``alsl_schema_version`` of the file.
    attrs : dict of str to Any
        Root attributes; ``packages``, ``overrides`` and ``inputs`` parsed from JSON.
    datasets : dict of str to ndarray or str
        Every dataset outside ``provenance/``, keyed by slash path. Scalar strings are
        ``str``, string arrays are numpy ``str`` arrays.
    group_attrs : dict of str to dict
        Attributes of every group and dataset outside ``provenance/`` (``{}`` if none),
        keyed by slash path.
    config_yaml : str
        The resolved configuration of the writing run.
    sealed : bool
        Whether the file carried a seal (the SHA-256 of its HDF5 part) and it matched; schema 1.0 files have none.
    sha256 : str
        SHA-256 of the whole file as it was read (what a stage that used it records as its input).
    summary : str or None
        The JSON record of the summary written beside it (``provenance/summary``); None if it holds none (not a
        run, or a run written before the record).
    """

    path: Path
    schema: str
    version: str
    attrs: dict[str, Any]
    datasets: dict[str, np.ndarray | str]
    group_attrs: dict[str, dict[str, Any]]
    config_yaml: str
    sealed: bool = False
    sha256: str = ""
    summary: str | None = None

    def __getitem__(self, key: str) -> np.ndarray | str:
        """Return the dataset at ``key``.

        Raises
        ------
        ArtifactError
            If there is no such dataset.
        """
        try:
            return self.datasets[_norm(key)]
        except KeyError:
            raise ArtifactError(f"{self.path} has no dataset {key!r}") from None

    def group(self, prefix: str) -> list[str]:
        """Names of the immediate children of a group, sorted.

        Parameters
        ----------
        prefix : str
            Group path (``""`` or ``"/"`` for the root).

        Raises
        ------
        ArtifactError
            If ``prefix`` is not a group of this artifact.
        """
        base = _norm(prefix)
        if base and (base not in self.group_attrs or base in self.datasets):
            raise ArtifactError(f"{self.path} has no group {prefix!r}")
        lead = base + "/" if base else ""
        return sorted(
            {
                name[len(lead) :].split("/")[0]
                for name in self.group_attrs
                if name.startswith(lead) and name != base
            }
        )

    @property
    def provenance(self) -> Provenance:
        """The :class:`Provenance` stored in the artifact."""
        missing = [name for name in _PROVENANCE_ATTRS if name not in self.attrs]
        if missing:
            raise ArtifactError(f"{self.path} lacks provenance attributes {missing}")
        return Provenance(
            alsl_version=str(self.attrs["alsl_version"]),
            git_sha=str(self.attrs["git_sha"]),
            git_dirty=bool(self.attrs["git_dirty"]),
            created_utc=str(self.attrs["created_utc"]),
            packages=dict(self.attrs["packages"]),
            overrides=list(self.attrs["overrides"]),
            config_yaml=self.config_yaml,
            inputs=dict(self.attrs["inputs"]),
        )


def _decode_attr(value: Any) -> Any:
    """Turn h5py attribute values into plain Python where that is lossless."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray) and value.dtype.kind in "OS":
        return [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in value.tolist()]
    return value


def _read_dataset(ds: h5py.Dataset) -> np.ndarray | str:
    import h5py

    if h5py.check_string_dtype(ds.dtype) is not None:
        text = ds.asstr()[()]
        return str(text) if ds.shape == () else np.asarray(text, dtype=str)
    return np.asarray(ds[()])


def _major(version: str) -> int | None:
    head = version.split(".")[0]
    return int(head) if head.isdigit() else None


def _check_root(path: Path, attrs: Mapping[str, Any], schema: str) -> None:
    """Schema name, completeness and major version, in that order."""
    found = attrs["alsl_schema"]
    if found != schema:
        raise ArtifactError(f"{path} is a {found!r} artifact, expected {schema!r}")
    if attrs.get("complete") is not True:
        raise ArtifactError(f"{path} is incomplete: the writer did not finish")
    version = str(attrs.get("alsl_schema_version", "missing"))
    ours = _major(SCHEMA_VERSIONS[schema])
    if _major(version) != ours:
        raise ArtifactError(f"{path} has schema version {version}, this alsl reads {ours}.x")


def parse_json(text: str, where: str) -> Any:
    """Parse JSON text that an artifact or a summary holds, refusing nesting deeper than :data:`JSON_DEPTH`.

    Parameters
    ----------
    text : str
        The JSON text.
    where : str
        The start of the error line (``<file>: cannot read <what>``).

    Returns
    -------
    Any
        The parsed value.

    Raises
    ------
    ArtifactError
        If the text is not JSON or nests deeper than :data:`JSON_DEPTH` (counted outside its strings, before
        it is parsed).
    """
    if not isinstance(text, str):
        raise ArtifactError(f"{where}: a {type(text).__name__}, expected JSON text")
    bare = np.frombuffer(_JSON_STRING.sub("", text).encode("utf-8", "surrogatepass"), dtype=np.uint8)
    steps = np.isin(bare, (ord("["), ord("{"))).astype(np.int64) - np.isin(bare, (ord("]"), ord("}")))
    depth = int(np.cumsum(steps).max(initial=0))
    if depth > JSON_DEPTH:
        raise ArtifactError(f"{where}: nested {depth} levels deep, more than the {JSON_DEPTH} of any JSON alsl "
                            "writes")
    try:
        return json.loads(text)
    except ValueError as exc:
        raise ArtifactError(f"{where}: not JSON ({exc})") from None


def _provenance_json(file: Path, attrs: dict[str, Any]) -> None:
    """Parse the JSON provenance attributes in place: a mapping or list of text each, else ArtifactError."""
    for name, kind in _JSON_TYPES.items():
        if name not in attrs:
            continue
        value = parse_json(attrs[name], f"{file}: cannot read its {name!r} attribute")
        items = list(value.items()) if isinstance(value, dict) else value if isinstance(value, list) else None
        texts = items is not None and all(
            isinstance(v, str) or (isinstance(v, tuple) and all(isinstance(p, str) for p in v)) for v in items)
        if not isinstance(value, kind) or not texts:
            held = (type(value).__name__ if not isinstance(value, kind) else
                    "mapping with non-text entries" if kind is dict else "list with non-text items")
            want = "a mapping of text to text" if kind is dict else "a list of text"
            raise ArtifactError(f"{file} is a malformed alsl artifact: its {name!r} attribute holds a {held}, "
                                f"expected {want}")
        attrs[name] = value


def _declared(shape: tuple[int, ...] | None, dtype: np.dtype) -> int:
    """The bytes an array of `shape` and `dtype` takes in memory (0 for a null dataspace, shape None)."""
    if shape is None:
        return 0
    return math.prod(shape) * max(int(dtype.itemsize), 1)


def _survey(file: Path, f: h5py.File, size: int) -> None:
    """Refuse, before any data is read, what an artifact cannot hold: data outside the file, sizes past it.

    Every link must be a hard link (no soft or external link), every dataset stored in the file (no HDF5
    external storage, no virtual dataset), and the declared sizes within the bounds of :data:`MAX_EXPANSION`.
    Only metadata is read (link tables, dataspaces, layouts).

    Raises
    ------
    ArtifactError
        Naming the file, the object and what it is.
    """
    import h5py

    stored, unpacked = 0, 0   # bytes that must lie in the file, bytes everything may unpack to

    def attributes(name: str, obj: h5py.HLObject) -> None:
        nonlocal stored
        for key in obj.attrs:
            aid = obj.attrs.get_id(key)
            stored += _declared(aid.shape, aid.dtype)
            if stored > size:
                raise ArtifactError(f"{file}: attribute {key!r} of {name or '/'!r} declares more bytes than the "
                                    f"{size}-byte file holds (a damaged or hostile file)")

    def link(name: str) -> None:
        nonlocal stored, unpacked
        kind = f.get(name, getlink=True)
        if not isinstance(kind, h5py.HardLink):
            what = "an external link" if isinstance(kind, h5py.ExternalLink) else "a soft link"
            raise ArtifactError(f"{file}: {name!r} is {what}, not an object stored in the file; an alsl artifact "
                                "holds only its own objects (refused before reading it)")
        obj = f[name]
        attributes(name, obj)
        if not isinstance(obj, h5py.Dataset):
            return
        if obj.is_virtual or obj.external:
            what = "a virtual dataset" if obj.is_virtual else "HDF5 external storage"
            raise ArtifactError(f"{file}: dataset {name!r} keeps its data in another file ({what}); an alsl "
                                "artifact holds all its data itself (refused before reading it)")
        nbytes = _declared(obj.shape, obj.dtype)
        unpacked += nbytes
        if obj.chunks is None:
            stored += nbytes
        if stored > size or unpacked > MAX_EXPANSION * size:
            raise ArtifactError(f"{file}: dataset {name!r} declares shape {obj.shape} of {obj.dtype} "
                                f"({nbytes} bytes), more than the {size}-byte file can hold (a damaged or "
                                "hostile file; refused before reading it)")

    attributes("", f)
    names: list[str] = []
    f.visit_links(names.append)   # an error raised inside h5py's visit would surface as a SystemError
    for name in names:
        link(name)


def _load(path: str | Path, schema: str | None) -> Artifact:
    """Open and load an alsl artifact; with ``schema``, also check root attributes and provenance."""
    import h5py

    file = Path(path)
    if not file.exists():
        raise ArtifactError(f"{file} does not exist")
    if not file.is_file():
        raise ArtifactError(f"{file} is not a file")
    if is_temporary(file):
        raise ArtifactError(f"{file} is not an artifact: {TEMPORARY_NOTE}")
    try:
        # read once: the seal, the parse and the input hash of provenance are all of these bytes, so a file
        # replaced or removed later changes none of them
        data = file.read_bytes()
    except OSError as exc:
        raise ArtifactError(f"{file} cannot be read: {exc.strerror or exc}") from exc
    except MemoryError:
        raise ArtifactError(f"{file} cannot be read: {file.stat().st_size} bytes do not fit in this process's "
                            "memory (no artifact alsl writes is that large)") from None
    sealed = _check_seal(file, data)
    try:
        with h5py.File(io.BytesIO(data), "r") as f:
            _survey(file, f, len(data))
            attrs = {name: _decode_attr(value) for name, value in f.attrs.items()}
            if "alsl_schema" not in attrs:
                raise ArtifactError(f"{file} is not an alsl artifact: a foreign HDF5 file (no alsl_schema "
                                    "attribute; another program wrote it)")
            bad = [k for k in ("alsl_schema", "alsl_schema_version", *_PROVENANCE_ATTRS[:4])
                   if k in attrs and not isinstance(attrs[k], str | bool)]
            if bad:
                raise ArtifactError(f"{file} is a malformed alsl artifact: root attribute(s) {bad} are not text")
            if schema is not None:
                _check_root(file, attrs, schema)
                missing = [name for name in _PROVENANCE_ATTRS if name not in attrs]
                missing += [] if _CONFIG_PATH in f else [_CONFIG_PATH]
                if missing:
                    raise ArtifactError(f"{file} lacks provenance entries {missing}")
            datasets: dict[str, np.ndarray | str] = {}
            group_attrs: dict[str, dict[str, Any]] = {}

            def visit(name: str, obj: h5py.HLObject) -> None:
                if _is_reserved(name):
                    return
                group_attrs[name] = {k: _decode_attr(v) for k, v in obj.attrs.items()}
                if isinstance(obj, h5py.Dataset):
                    datasets[name] = _read_dataset(obj)

            f.visititems(visit)
            config = _read_dataset(f[_CONFIG_PATH]) if _CONFIG_PATH in f else ""
            summary = _read_dataset(f[_SUMMARY_PATH]) if _SUMMARY_PATH in f else None
    except ArtifactError:
        raise
    except OSError as exc:
        detail = " ".join(str(exc).split())
        raise ArtifactError(f"{file} is not an alsl artifact: not a readable HDF5 file (truncated, or not HDF5 "
                            f"at all): {detail}") from exc
    except (RuntimeError, KeyError, ValueError, TypeError, UnicodeDecodeError) as exc:
        # libhdf5 reports damaged metadata (bad checksums, sizes past the buffer) through these
        detail = " ".join(str(exc).split())
        raise ArtifactError(f"{file} is a damaged HDF5 file (its metadata cannot be read): {detail}") from exc
    _provenance_json(file, attrs)
    return Artifact(
        path=file,
        schema=str(attrs["alsl_schema"]),
        version=str(attrs.get("alsl_schema_version", "unknown")),
        attrs=attrs,
        datasets=dict(sorted(datasets.items())),
        group_attrs=dict(sorted(group_attrs.items())),
        config_yaml=str(config),
        sealed=sealed,
        sha256=hashlib.sha256(data).hexdigest(),
        summary=None if summary is None else str(summary),
    )


def _fmt_shape(shape: tuple[int | None, ...]) -> str:
    inner = ", ".join("any" if n is None else str(n) for n in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def _shape_ok(shape: tuple[int, ...], expected: tuple[int | None, ...]) -> bool:
    return len(shape) == len(expected) and all(
        e is None or e == n for n, e in zip(shape, expected, strict=True)
    )


def _nonfinite_allowed(art: Artifact, name: str) -> bool:
    """True if the dataset, one of its groups, or the root opts out of the finiteness check."""
    parts = name.split("/")
    owners = ["/".join(parts[:i]) for i in range(len(parts), 0, -1)]
    chain = [art.group_attrs.get(owner, {}) for owner in owners] + [art.attrs]
    return any(attrs.get(ALLOW_NONFINITE) is True for attrs in chain)


def read_artifact(
    path: str | Path,
    schema: str,
    required: Mapping[str, tuple[int | None, ...] | None] = _NO_REQUIREMENTS,
) -> Artifact:
    """Read and check an artifact.

    Parameters
    ----------
    path : str or Path
        File to read.
    schema : str
        Expected schema, a key of :data:`SCHEMA_VERSIONS`.
    required : mapping of str to tuple or None, optional
        Datasets that must exist, with their shape; ``None`` on an axis means any size,
        a value of ``None`` means any shape.

    Returns
    -------
    Artifact
        The fully loaded artifact.

    Raises
    ------
    ArtifactError
        One line naming the file and the problem, if the file is missing, unreadable
        (truncated or not HDF5), foreign, of another schema, incomplete, of another
        schema major version, lacks a required dataset or shape, or holds non-finite
        numbers in a dataset not marked ``allow_nonfinite``.
    """
    if schema not in SCHEMA_VERSIONS:
        raise ArtifactError(f"unknown schema {schema!r}; known: {', '.join(sorted(SCHEMA_VERSIONS))}")
    art = _load(path, schema)
    for key, expected in required.items():
        name = _norm(key)
        if name not in art.datasets:
            raise ArtifactError(f"{art.path} lacks required dataset {name!r}")
        shape = np.shape(art.datasets[name])
        if expected is not None and not _shape_ok(shape, tuple(expected)):
            raise ArtifactError(
                f"{art.path}: dataset {name!r} has shape {_fmt_shape(shape)}, expected {_fmt_shape(tuple(expected))}"
            )
    bad = []
    for name, value in art.datasets.items():
        if isinstance(value, np.ndarray) and value.dtype.kind in "fc" and not _nonfinite_allowed(art, name):
            count = int(value.size - np.count_nonzero(np.isfinite(value)))
            if count:
                bad.append(f"{name!r} ({count} non-finite)")
    if bad:
        raise ArtifactError(
            f"{art.path} holds non-finite values in dataset {', '.join(bad)}; "
            f"mark it {ALLOW_NONFINITE}=True if that is expected"
        )
    return art


@contextlib.contextmanager
def reading(path: str | Path):
    """Turn errors made while reading an artifact's contents into one ArtifactError naming the file.

    A missing attribute, a value of the wrong type or shape, a stored config this alsl cannot validate.
    """
    try:
        yield
    except ArtifactError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        what = " ".join(str(exc).split()) or "(no detail)"
        raise ArtifactError(f"{path} is a malformed alsl artifact: {type(exc).__name__}: {what}") from exc


def data_digest(art: Artifact) -> str:
    """SHA-256 of every dataset outside ``provenance/`` (name, dtype, shape and bytes, in name order).

    Two artifacts with one digest hold byte-identical data; provenance (time, git state, packages) and
    attributes are left out, so reruns of one config and seed compare equal.
    """
    h = hashlib.sha256()
    for name, value in art.datasets.items():
        if isinstance(value, str) or (isinstance(value, np.ndarray) and value.dtype.kind == "U"):
            raw, kind, shape = "\0".join(np.ravel(value).tolist()).encode(), "str", np.shape(value)
        else:
            a = np.ascontiguousarray(value)
            raw, kind, shape = a.tobytes(), a.dtype.str, a.shape
        h.update(f"{name}|{kind}|{shape}|{len(raw)}|".encode())
        h.update(raw)
    return h.hexdigest()


def describe(path: str | Path) -> str:
    """Summarise an artifact for ``alsl inspect``.

    Works on any alsl artifact, including incomplete ones and other schema versions. A folder is listed instead:
    a line per ``.h5`` file under it (an artifact's schema, completeness and status, or why it is not one) and
    per temporary file of an unfinished write.

    Parameters
    ----------
    path : str or Path
        File (or folder) to describe.

    Returns
    -------
    str
        Multi-line text: schema and version, completeness, provenance, user root
        attributes and a sorted table of datasets with shape and dtype.

    Raises
    ------
    ArtifactError
        If the file is missing, unreadable, or not an alsl artifact.
    """
    if Path(path).is_dir():
        return _describe_folder(Path(path))
    art = _load(path, None)
    a = art.attrs
    ours = SCHEMA_VERSIONS.get(art.schema)
    note = ""
    if ours is None:
        note = " (schema unknown to this alsl)"
    elif _major(art.version) != _major(ours):
        note = f" (this alsl reads {_major(ours)}.x)"
    lines = [
        str(art.path),
        f"  schema:    {art.schema} {art.version}{note}",
        f"  complete:  {'yes' if a.get('complete') is True else 'NO (the writer did not finish)'}",
        f"  seal:      {'sha256 of the file verified' if art.sealed else 'none (written before schema 1.1)'}",
        f"  alsl:      {a.get('alsl_version', 'unknown')}",
        f"  git:       {a.get('git_sha', 'unknown')}{' (dirty)' if a.get('git_dirty') else ''}",
        f"  created:   {a.get('created_utc', 'unknown')}",
        f"  overrides: {' '.join(a.get('overrides', [])) or '(none)'}",
    ]
    packages = a.get("packages", {})
    if packages:
        lines.append("  packages:  " + ", ".join(f"{k} {v}" for k, v in sorted(packages.items())))
    inputs = a.get("inputs", {})
    lines.append("  inputs:" + ("" if inputs else "    (none)"))
    lines += [f"    {p}  sha256:{digest}" for p, digest in sorted(inputs.items())]
    lines.append(f"  config:    {len(art.config_yaml)} characters at {_CONFIG_PATH}")
    if art.summary is not None:
        lines.append(f"  summary:   a record of the summary.json beside it, {len(art.summary)} characters at "
                     f"{_SUMMARY_PATH} (readers check that summary against it)")
    lines.append(f"  data:      sha256:{data_digest(art)} (the datasets; equal for reruns of one config and seed)")
    user = {k: v for k, v in a.items() if k not in _RESERVED_ROOT_ATTRS}
    if user:
        lines.append("  attributes:")
        lines += [f"    {k} = {v!r}" for k, v in sorted(user.items())]
    lines.append(f"  datasets ({len(art.datasets)}):")
    rows = [
        (name, _fmt_shape(np.shape(v)), "str" if isinstance(v, str) or v.dtype.kind == "U" else str(v.dtype))
        for name, v in art.datasets.items()
    ]
    width = max((len(r[0]) for r in rows), default=0)
    shape_width = max((len(r[1]) for r in rows), default=0)
    lines += [f"    {name:<{width}}  {shape:<{shape_width}}  {dtype}" for name, shape, dtype in rows]
    return "\n".join(lines)


def _describe_folder(folder: Path) -> str:
    """One line per artifact (or non-artifact .h5 file) and per stray temporary file under ``folder``."""
    files = sorted(p for p in folder.rglob("*") if p.is_file() and (p.suffix == ".h5" or is_temporary(p)))
    lines = [f"{folder}: {len(files)} file(s)"]
    for p in files:
        rel = p.relative_to(folder)
        if is_temporary(p):
            lines.append(f"  {rel}  ignored: {TEMPORARY_NOTE}")
            continue
        try:
            art = _load(p, None)
        except ArtifactError as err:
            lines.append(f"  {rel}  {str(err).removeprefix(str(p)).removeprefix(':').lstrip()}")
            continue
        done = "complete" if art.attrs.get("complete") is True else "INCOMPLETE"
        status = f", status {art.attrs[STATUS]}" if STATUS in art.attrs else ""
        lines.append(f"  {rel}  {art.schema} {art.version}, {done}{status}")
    return "\n".join(lines)
