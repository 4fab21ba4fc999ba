"""Tests of alsl_cli.pipeline.artifacts: round trips, atomic writes and the reader's checks."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import edited

from alsl_cli.pipeline import artifacts
from alsl_cli.pipeline.artifacts import (
    SCHEMA_VERSIONS,
    Provenance,
    collect_provenance,
    describe,
    read_artifact,
    seal,
    sha256_file,
    write_artifact,
)
from alsl_cli.pipeline.errors import ArtifactError

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

CONFIG = 'seed: 3\ncritic:\n  width: 64\n  name: "café"\n'


def make_provenance(config_yaml: str = CONFIG, **changes) -> Provenance:
    fields = {
        "alsl_version": "0.1.0",
        "git_sha": "0123456789abcdef0123456789abcdef01234567",
        "git_dirty": True,
        "created_utc": "2024-05-01T12:00:00+00:00",
        "packages": {"numpy": "2.0.0", "h5py": "3.11.0"},
        "overrides": ["seed=3", "critic.width=64"],
        "config_yaml": config_yaml,
        "inputs": {"/data/task.h5": "ab" * 32},
    }
    fields.update(changes)
    return Provenance(**fields)


def small(path: Path, datasets=None, attrs=None, schema: str = "alsl.task") -> Path:
    datasets = {"critic/weights": np.ones((3, 4))} if datasets is None else datasets
    return write_artifact(path, schema, datasets, attrs, make_provenance())


def tmp_files(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.endswith(".tmp")]


# --- round trip -----------------------------------------------------------------------------------


def test_round_trip_values_dtypes_and_attrs(tmp_path):
    datasets = {
        "t": np.linspace(0.0, 1.0, 5),
        "counts": np.array([1, 2, 3], dtype=np.int32),
        "critic/weights": np.arange(12, dtype=np.float32).reshape(3, 4),
        "tasks/task01/mean": np.array([0.5, -0.5]),
        "tasks/task02/mean": np.array([1.5, 2.5]),
        "flags": np.array([True, False]),
        "note": "a string dataset — ünïcode",
        "names": ["alpha", "beta", "γάμμα"],
    }
    attrs = {
        "/": {"n_tasks": 2, "dt": 0.01, "label": "offline", "ok": True, "tags": ["a", "b"]},
        "tasks": {"kind": "bank", "gains": np.array([1.0, 2.0]), "empty": []},
        "critic/weights": {"allow_nonfinite": False},
    }
    out = write_artifact(
        tmp_path / "sub" / "dir" / "task.h5", "alsl.task", datasets, attrs, make_provenance()
    )
    assert out == tmp_path / "sub" / "dir" / "task.h5"

    art = read_artifact(out, "alsl.task")
    assert art.schema == "alsl.task"
    assert art.version == SCHEMA_VERSIONS["alsl.task"]
    for key in ("t", "counts", "critic/weights", "tasks/task01/mean", "flags"):
        np.testing.assert_array_equal(art[key], datasets[key])
        assert art[key].dtype == np.asarray(datasets[key]).dtype, key
    assert art["note"] == datasets["note"] and isinstance(art["note"], str)
    assert art["names"].tolist() == datasets["names"]
    assert art["names"].dtype.kind == "U"
    assert set(art.datasets) == set(datasets)

    root = art.attrs
    assert root["n_tasks"] == 2 and isinstance(root["n_tasks"], int)
    assert root["dt"] == 0.01 and root["label"] == "offline" and root["ok"] is True
    assert root["tags"] == ["a", "b"]
    assert root["complete"] is True and root["alsl_schema"] == "alsl.task"
    assert art.group_attrs["tasks"]["kind"] == "bank"
    assert art.group_attrs["tasks"]["empty"] == []
    np.testing.assert_array_equal(art.group_attrs["tasks"]["gains"], [1.0, 2.0])
    assert art.group_attrs["critic/weights"] == {"allow_nonfinite": False}
    assert art.group_attrs["tasks/task01"] == {}

    assert art.group("tasks") == ["task01", "task02"]
    assert art.group("/") == ["counts", "critic", "flags", "names", "note", "t", "tasks"]
    assert art.group("tasks/task01") == ["mean"]


def test_provenance_and_config_round_trip(tmp_path):
    big = "".join(f"key_{i:05d}: value with ünïcode {i}\n" for i in range(3000))
    assert len(big.encode()) > 70 * 1024
    prov = make_provenance(config_yaml=big)
    path = write_artifact(tmp_path / "run.h5", "alsl.run", {"x": np.zeros(2)}, None, prov)
    art = read_artifact(path, "alsl.run")
    assert art.config_yaml == big
    assert art.provenance == prov
    assert art.attrs["overrides"] == prov.overrides
    assert art.attrs["packages"] == prov.packages
    assert art.attrs["inputs"] == prov.inputs
    with h5py.File(path, "r") as f:
        # JSON text on disk, config as a dataset rather than an attribute.
        assert json.loads(f.attrs["packages"]) == prov.packages
        assert "config_yaml" not in f.attrs
        assert f["provenance/config"].asstr()[()] == big
    assert "provenance" not in art.group("/")
    assert not any(k.startswith("provenance") for k in art.datasets)


def test_getitem_and_group_errors_name_file_and_key(tmp_path):
    art = read_artifact(small(tmp_path / "a.h5"), "alsl.task")
    with pytest.raises(ArtifactError, match=r"a\.h5.*'nope'"):
        art["nope"]
    with pytest.raises(ArtifactError, match="no group 'critic/weights'"):
        art.group("critic/weights")
    with pytest.raises(KeyError):
        art.datasets["nope"]


def test_write_rejects_bad_input(tmp_path):
    with pytest.raises(ArtifactError, match="unknown schema"):
        write_artifact(tmp_path / "x.h5", "alsl.nope", {}, None, make_provenance())
    with pytest.raises(ArtifactError, match="reserved"):
        small(tmp_path / "x.h5", datasets={"provenance/config": "x"})
    with pytest.raises(ArtifactError, match="reserved"):
        small(tmp_path / "x.h5", attrs={"/": {"complete": False}})
    with pytest.raises(ArtifactError, match="unsupported"):
        small(tmp_path / "x.h5", datasets={"bad": np.array([object()])})
    with pytest.raises(ArtifactError, match="mixes"):
        small(tmp_path / "x.h5", datasets={"bad": ["a", 1]})
    assert not (tmp_path / "x.h5").exists()
    assert tmp_files(tmp_path) == []


# --- atomic writing -------------------------------------------------------------------------------


def test_complete_is_the_last_root_attribute(tmp_path):
    path = small(tmp_path / "a.h5", attrs={"/": {"zz_user": 1}})
    with h5py.File(path, "r") as f:
        names = list(f.attrs)
    assert names[-1] == "complete"
    assert {"alsl_schema", "alsl_schema_version", "zz_user", "git_sha"} <= set(names[:-1])


def _fail_on(monkeypatch, failing_name: str) -> list[str]:
    """Make setting the root attribute ``failing_name`` raise; return the names set before it."""
    seen: list[str] = []
    original = h5py.AttributeManager.__setitem__

    def setitem(self, name, value):
        if name == failing_name:
            raise RuntimeError("disk on fire")
        seen.append(name)
        original(self, name, value)

    monkeypatch.setattr(h5py.AttributeManager, "__setitem__", setitem)
    return seen


def test_failure_while_writing_complete_leaves_no_file(tmp_path, monkeypatch):
    seen = _fail_on(monkeypatch, "complete")
    target = tmp_path / "out" / "a.h5"
    with pytest.raises(RuntimeError, match="disk on fire"):
        small(target, attrs={"/": {"user": 1}, "critic": {"k": 2}})
    # Everything else was already written when `complete` came up.
    assert {"alsl_schema", "alsl_schema_version", "alsl_version", "inputs", "user", "k"} <= set(seen)
    assert not target.exists()
    # the file is built in memory: a failure before it is whole leaves nothing on disk, not even its folder
    assert not target.parent.exists()


def test_failure_keeps_existing_file_intact(tmp_path, monkeypatch):
    target = tmp_path / "a.h5"
    small(target, datasets={"v": np.array([1.0, 2.0])})
    before = target.read_bytes()
    _fail_on(monkeypatch, "alsl_schema")
    with pytest.raises(RuntimeError):
        small(target, datasets={"v": np.array([9.0])})
    monkeypatch.undo()
    assert target.read_bytes() == before
    np.testing.assert_array_equal(read_artifact(target, "alsl.task")["v"], [1.0, 2.0])
    assert tmp_files(tmp_path) == []


def test_failure_in_replace_removes_temp_file(tmp_path, monkeypatch):
    def boom(src, dst):
        raise OSError("replace failed")

    monkeypatch.setattr(artifacts.os, "replace", boom)
    with pytest.raises(OSError, match="replace failed"):
        small(tmp_path / "a.h5")
    assert list(tmp_path.iterdir()) == []


def test_overwrite_replaces_content_and_mode_follows_umask(tmp_path):
    target = tmp_path / "a.h5"
    old = os.umask(0o027)
    try:
        small(target, datasets={"v": np.array([1.0])})
        small(target, datasets={"v": np.array([2.0, 3.0])})
    finally:
        os.umask(old)
    np.testing.assert_array_equal(read_artifact(target, "alsl.task")["v"], [2.0, 3.0])
    assert target.stat().st_mode & 0o777 == 0o640
    assert tmp_files(tmp_path) == []


# --- reader checks --------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(ArtifactError, match=r"nothere\.h5 does not exist"):
        read_artifact(tmp_path / "nothere.h5", "alsl.task")


def test_truncated_file(tmp_path):
    path = small(tmp_path / "a.h5", datasets={"w": np.random.default_rng(0).normal(size=(200, 50))})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactError, match="is damaged: its bytes do not match the checksum") as info:
        read_artifact(path, "alsl.task")
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)
    with pytest.raises(ArtifactError, match="truncated"):
        describe(path)


def test_an_edit_outside_alsl_breaks_the_seal_until_resealed(tmp_path):
    path = small(tmp_path / "a.h5")
    assert read_artifact(path, "alsl.task").sealed
    with h5py.File(path, "r+") as f:
        f.attrs["note"] = "edited by hand"
    with pytest.raises(ArtifactError, match="edited outside alsl"):
        read_artifact(path, "alsl.task")
    seal(path)
    assert read_artifact(path, "alsl.task").attrs["note"] == "edited by hand"


def test_a_zeroed_seal_is_damage_and_an_unsealed_file_reads_as_schema_1_0(tmp_path):
    path = small(tmp_path / "a.h5")
    raw = bytearray(path.read_bytes())
    path.write_bytes(bytes(512) + bytes(raw[512:]))
    with pytest.raises(ArtifactError, match="seal .* is overwritten"):
        read_artifact(path, "alsl.task")
    old = tmp_path / "old.h5"   # a schema 1.0 file: no user block, no seal
    with h5py.File(old, "w") as f, h5py.File(small(tmp_path / "b.h5"), "r") as g:
        for k, v in g.attrs.items():
            f.attrs[k] = v
        for name in ("critic/weights", "provenance/config"):
            g.copy(name, f, name=name)
        f.attrs["alsl_schema_version"] = "1.0.0"
    art = read_artifact(old, "alsl.task")
    assert not art.sealed and "none (written before schema 1.1)" in describe(old)


def test_text_file_named_h5(tmp_path):
    path = tmp_path / "notes.h5"
    path.write_text("just some text\n")
    with pytest.raises(ArtifactError, match=r"notes\.h5 is not an alsl artifact: not a readable HDF5 file"):
        read_artifact(path, "alsl.task")


def test_foreign_hdf5_file(tmp_path):
    path = tmp_path / "foreign.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(ArtifactError, match=r"foreign\.h5 is not an alsl artifact: a foreign HDF5 file.*alsl_schema"):
        read_artifact(path, "alsl.task")
    with pytest.raises(ArtifactError, match="foreign"):
        describe(path)


def test_wrong_schema_name(tmp_path):
    path = small(tmp_path / "bank.h5", schema="alsl.bank")
    with pytest.raises(ArtifactError, match=r"bank\.h5 is a 'alsl\.bank' artifact, expected 'alsl\.task'"):
        read_artifact(path, "alsl.task")
    with pytest.raises(ArtifactError, match="unknown schema"):
        read_artifact(path, "alsl.nope")


def test_newer_schema_major(tmp_path):
    path = small(tmp_path / "a.h5")
    with edited(path) as f:
        f.attrs["alsl_schema_version"] = "99.0.0"
    with pytest.raises(ArtifactError, match=r"schema version 99\.0\.0, this alsl reads 1\.x") as info:
        read_artifact(path, "alsl.task")
    assert str(path) in str(info.value)
    assert "this alsl reads 1.x" in describe(path)


def test_newer_minor_is_accepted(tmp_path):
    path = small(tmp_path / "a.h5")
    with edited(path) as f:
        f.attrs["alsl_schema_version"] = "1.7.2"
    assert read_artifact(path, "alsl.task").version == "1.7.2"


@pytest.mark.parametrize("value", [False, None])
def test_incomplete_file(tmp_path, value):
    path = small(tmp_path / "a.h5")
    with edited(path) as f:
        if value is None:
            del f.attrs["complete"]
        else:
            f.attrs["complete"] = value
    with pytest.raises(ArtifactError, match=r"a\.h5 is incomplete: the writer did not finish"):
        read_artifact(path, "alsl.task")
    assert "NO (the writer did not finish)" in describe(path)


def test_missing_provenance_is_reported(tmp_path):
    path = small(tmp_path / "a.h5")
    with edited(path) as f:
        del f["provenance/config"]
        del f.attrs["git_sha"]
    with pytest.raises(ArtifactError, match=r"lacks provenance entries \['git_sha', 'provenance/config'\]"):
        read_artifact(path, "alsl.task")


def test_required_datasets_and_shapes(tmp_path):
    path = small(tmp_path / "a.h5", datasets={"critic/weights": np.ones((3, 4)), "t": np.zeros(7), "s": "x"})
    art = read_artifact(path, "alsl.task", {"critic/weights": (3, None), "t": None, "s": ()})
    assert art["t"].shape == (7,)
    with pytest.raises(ArtifactError, match=r"a\.h5 lacks required dataset 'actor/weights'"):
        read_artifact(path, "alsl.task", {"actor/weights": None})
    with pytest.raises(ArtifactError, match=r"'critic/weights' has shape \(3, 4\), expected \(4, any\)"):
        read_artifact(path, "alsl.task", {"critic/weights": (4, None)})
    with pytest.raises(ArtifactError, match=r"'t' has shape \(7,\), expected \(7, 1\)"):
        read_artifact(path, "alsl.task", {"t": (7, 1)})


def test_nonfinite_values_are_rejected_with_name_and_count(tmp_path):
    w = np.ones((3, 4))
    w[0, 0], w[1, 2], w[2, 3] = np.nan, np.inf, -np.inf
    path = small(tmp_path / "a.h5", datasets={"critic/weights": w, "ok": np.zeros(3), "i": np.arange(3)})
    with pytest.raises(
        ArtifactError, match=r"a\.h5 holds non-finite values in dataset 'critic/weights' \(3 non-finite\)"
    ):
        read_artifact(path, "alsl.task")


def test_nonfinite_allowed_on_dataset_or_group(tmp_path):
    nan = np.array([1.0, np.nan])
    on_dataset = small(
        tmp_path / "a.h5", datasets={"run/cost": nan}, attrs={"run/cost": {"allow_nonfinite": True}}
    )
    np.testing.assert_array_equal(read_artifact(on_dataset, "alsl.task")["run/cost"], nan)
    on_group = small(
        tmp_path / "b.h5",
        datasets={"run/cost": nan, "other": np.array([np.nan])},
        attrs={"run": {"allow_nonfinite": True}},
    )
    # The opt-out covers the group's datasets only, not the rest of the file.
    with pytest.raises(ArtifactError, match=r"'other' \(1 non-finite\)") as info:
        read_artifact(on_group, "alsl.task")
    assert "run/cost" not in str(info.value)


# --- describe -------------------------------------------------------------------------------------


def test_describe_lists_schema_provenance_and_datasets(tmp_path):
    path = small(
        tmp_path / "a.h5",
        datasets={"critic/weights": np.ones((3, 4)), "t": np.zeros(5, dtype=np.int16), "names": ["a", "b"]},
        attrs={"/": {"seed": 3}},
    )
    text = describe(path)
    assert str(path) in text
    assert "alsl.task 1.1.0" in text
    assert "0123456789abcdef0123456789abcdef01234567 (dirty)" in text
    assert "seed=3 critic.width=64" in text
    assert "/data/task.h5" in text and "ab" * 32 in text
    assert "seed = 3" in text
    lines = text.splitlines()
    rows = [line.split() for line in lines[lines.index("  datasets (3):") + 1 :]]
    assert rows == [
        ["critic/weights", "(3,", "4)", "float64"],
        ["names", "(2,)", "str"],
        ["t", "(5,)", "int16"],
    ]


def test_describe_missing_file(tmp_path):
    with pytest.raises(ArtifactError, match="does not exist"):
        describe(tmp_path / "none.h5")


# --- issue 24: a reader reads the file's own objects only, of sizes the file can hold -------------------------


def _virtual(f, other: Path) -> None:
    layout = h5py.VirtualLayout(shape=(4,), dtype="f8")
    layout[:] = h5py.VirtualSource(str(other), "x", shape=(4,))
    f.create_virtual_dataset("train/v", layout)


HOSTILE = {   # what a file holds -> the words of the refusal (each names the object)
    "external storage": (lambda f, secret: f.create_dataset("train/leak", shape=(12,), dtype="u1",
                                                           external=[(str(secret), 0, 12)]),
                         "dataset 'train/leak' keeps its data in another file (HDF5 external storage)"),
    "virtual dataset": (lambda f, secret: _virtual(f, secret.with_name("other.h5")),
                        "dataset 'train/v' keeps its data in another file (a virtual dataset)"),
    "external link": (lambda f, secret: f.__setitem__("train/el", h5py.ExternalLink(str(secret), "/x")),
                      "'train/el' is an external link, not an object stored in the file"),
    "soft link": (lambda f, secret: f.__setitem__("train/sl", h5py.SoftLink("/critic/weights")),
                  "'train/sl' is a soft link, not an object stored in the file"),
    "external config": (lambda f, secret: (f.__delitem__("provenance/config"),
                                           f.__setitem__("provenance/config", h5py.ExternalLink(str(secret), "/c"))),
                        "'provenance/config' is an external link"),
    "1e12 rows never written": (lambda f, secret: f.create_dataset("train/huge", shape=(10**12, 2), dtype="f8"),
                                "dataset 'train/huge' declares shape (1000000000000, 2) of float64"),
    "1e12 rows in chunks": (lambda f, secret: f.create_dataset("train/huge", shape=(10**12,), chunks=(1000,),
                                                               dtype="f8", compression="gzip"),
                            "dataset 'train/huge' declares shape (1000000000000,) of float64"),
    # each declares half the file's bytes, never written (reads as fill values): together more than it holds
    "unwritten datasets": (lambda f, secret: [f.create_dataset(f"train/c{i}", shape=(f.id.get_filesize() // 16,),
                                                               dtype="f8") for i in range(5)],
                           "bytes), more than the"),
    "packages nested 100,000 deep": (lambda f, secret: f.attrs.__setitem__("packages", "[" * 10**5 + "]" * 10**5),
                                     "cannot read its 'packages' attribute: nested 100000 levels deep"),
    "packages a list": (lambda f, secret: f.attrs.__setitem__("packages", "[1, 2]"),
                        "its 'packages' attribute holds a list, expected a mapping of text to text"),
    "overrides a mapping": (lambda f, secret: f.attrs.__setitem__("overrides", '{"seed": "1"}'),
                            "its 'overrides' attribute holds a dict, expected a list of text"),
    "inputs of numbers": (lambda f, secret: f.attrs.__setitem__("inputs", '{"/a/task.h5": 3}'),
                          "its 'inputs' attribute holds a mapping with non-text entries"),
    "overrides not JSON": (lambda f, secret: f.attrs.__setitem__("overrides", "[seed=1"),
                           "cannot read its 'overrides' attribute: not JSON"),
}


@pytest.mark.parametrize("case", HOSTILE)
def test_readers_refuse_what_is_not_the_files_own_or_past_its_size_before_reading(tmp_path, case, monkeypatch):
    """Before: external storage and a virtual dataset were read (a secret file's bytes became the artifact's
    data), links were followed or skipped unseen, 1e12 declared rows were allocated (MemoryError), deep JSON
    overflowed the stack (RecursionError) and a list for a mapping passed: now each is one ArtifactError naming
    the file and the object, raised before any dataset is read (for `alsl inspect` too)."""
    import h5py as h5py_module

    secret = tmp_path / "secret.txt"
    secret.write_text("TOP SECRET!!")
    path = small(tmp_path / "a.h5", datasets={"critic/weights": np.ones((3, 4)), "big": np.zeros(4000)})
    build, words = HOSTILE[case]
    with edited(path) as f:
        build(f, secret)
    reads = []
    monkeypatch.setattr(h5py_module.Dataset, "__getitem__",
                        lambda self, key, _real=h5py_module.Dataset.__getitem__: reads.append(self.name) or
                        _real(self, key))
    for reader in (lambda: read_artifact(path, "alsl.task"), lambda: describe(path)):
        with pytest.raises(ArtifactError) as err:
            reader()
        assert str(err.value).startswith(str(path)) and words in str(err.value), str(err.value)
        assert "\n" not in str(err.value) and "SECRET" not in str(err.value)
    if "JSON" not in words and "attribute" not in words:
        assert reads == [], f"read {reads} before refusing"
    assert words in describe(tmp_path).splitlines()[1]   # the folder listing says why, on the file's line


def test_the_bounds_leave_every_legitimate_size_alone(tmp_path):
    """Datasets that fill most of the file, string arrays, an empty dataset and large attributes read as
    written: the bounds are the file's own size."""
    data = {"a": np.arange(200_000.0), "b": np.zeros((0, 3)), "names": ["x" * 50] * 1000, "s": "text " * 10_000}
    path = small(tmp_path / "a.h5", datasets=data, attrs={"a": {"w": np.ones(4000)}})
    art = read_artifact(path, "alsl.task")
    assert np.array_equal(art["a"], data["a"]) and art["b"].shape == (0, 3) and len(art["names"]) == 1000
    assert art.group_attrs["a"]["w"].shape == (4000,)


# --- provenance -----------------------------------------------------------------------------------


def test_sha256_file_matches_hashlib(tmp_path):
    path = tmp_path / "blob.bin"
    payload = os.urandom(3 * 1024 * 1024 + 17)
    path.write_bytes(payload)
    assert sha256_file(path) == hashlib.sha256(payload).hexdigest()
    with pytest.raises(ArtifactError, match="cannot hash"):
        sha256_file(tmp_path / "missing.bin")


def test_collect_provenance_hashes_inputs_and_lists_packages(tmp_path, monkeypatch):
    task = small(tmp_path / "task.h5")
    monkeypatch.chdir(tmp_path)
    # A relative path and the same file given absolutely are one input, keyed absolutely.
    prov = collect_provenance(["seed=1"], CONFIG, ["task.h5", task])
    assert prov.inputs == {str(task.resolve()): hashlib.sha256(task.read_bytes()).hexdigest()}
    assert prov.overrides == ["seed=1"] and prov.config_yaml == CONFIG
    expected = {
        "numpy",
        "scipy",
        "h5py",
        "hydra-core",
        "omegaconf",
        "pydantic",
        "typer",
        "rich",
        "matplotlib",
    }
    assert expected <= set(prov.packages)
    assert prov.packages["numpy"] == np.__version__
    assert prov.packages["h5py"] == h5py.__version__
    assert prov.created_utc.endswith("+00:00")
    with pytest.raises(ArtifactError, match="cannot hash"):
        collect_provenance([], CONFIG, [tmp_path / "missing.h5"])


def test_collect_provenance_marks_missing_packages(monkeypatch):
    monkeypatch.setattr(artifacts, "_PACKAGES", ("numpy", "surely-not-installed-pkg"))
    prov = collect_provenance([], "")
    assert prov.packages["surely-not-installed-pkg"] == "missing"
    assert prov.packages["numpy"] == np.__version__


def _fake_git(outputs: dict[str, str]):
    calls = []

    def run(cmd, **kwargs):
        calls.append((cmd, kwargs["cwd"]))
        return subprocess.CompletedProcess(cmd, 0, stdout=outputs[cmd[1]], stderr="")

    return run, calls


def test_collect_provenance_reads_git_state(monkeypatch):
    sha = "f" * 40
    run, calls = _fake_git({"rev-parse": sha + "\n", "status": " M alsl_cli/x.py\n"})
    monkeypatch.setattr(artifacts.subprocess, "run", run)
    prov = collect_provenance([], "")
    assert (prov.git_sha, prov.git_dirty) == (sha, True)
    assert calls[0][0] == ["git", "rev-parse", "HEAD"]
    assert calls[1][0] == ["git", "status", "--porcelain"]
    assert calls[0][1] == Path(artifacts.__file__).resolve().parents[2]   # the repository root

    run, _ = _fake_git({"rev-parse": sha + "\n", "status": ""})
    monkeypatch.setattr(artifacts.subprocess, "run", run)
    assert collect_provenance([], "").git_dirty is False


@pytest.mark.parametrize(
    "error",
    [
        FileNotFoundError("git"),
        subprocess.CalledProcessError(128, ["git"]),
        subprocess.TimeoutExpired("git", 10),
    ],
)
def test_collect_provenance_without_git(monkeypatch, error):
    def run(cmd, **kwargs):
        raise error

    monkeypatch.setattr(artifacts.subprocess, "run", run)
    prov = collect_provenance([], "")
    assert (prov.git_sha, prov.git_dirty) == ("unknown", False)
