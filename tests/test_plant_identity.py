"""A user plant's identity is its code and its parameters' values, not its override keys (issue 24, item 3).

`plant_signature` (what banks record and runs compare) and `config_hash` (what offline.resume compares) of a
user plant hold every parameter's value, defaults included, and the digest of its code (alsl_cli.model.identity):
an explicit default is the default; an edit of the class, of a helper it calls or of a constant it reads is
noticed, and the refusal names the parameter or the code; comments and docstrings do not count. The build-time
contract checks cover the dtype (complex, int, object refused) and several batch sizes.
"""

from __future__ import annotations

import importlib
import json
import sys
import textwrap

import numpy as np
import pytest
from conftest import SHORT_RUN, SHORT_TASK, error_line, online_config

from alsl_cli.model.identity import code_digest
from alsl_cli.model.plants import PlantError, load_plant
from alsl_cli.pipeline.config import CODE_KEY, config_hash
from alsl_cli.pipeline.stages import _plant_difference, plant_signature

PLANT = '''
from dataclasses import dataclass

import numpy as np

from alsl_cli.model.plants import Plant

GAIN = {gain}


def gust(x):
    """The breeze's shape."""
    return {gust}


@dataclass(frozen=True)
class Breeze(Plant):
    """A planar vehicle in a breeze of strength cx."""

    cx: float = {cx}
    n: int = 2
    m: int = 2

    def f(self, x):
        x = np.asarray(x, dtype=float)  # {comment}
        return np.stack([self.cx * gust(x[..., 0]), -GAIN * x[..., 1]], axis=-1)

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.eye(2), x.shape[:-1] + (2, 2))
'''

DEFAULTS = {"gain": "0.5", "gust": "np.sin(x)", "cx": "0.2", "comment": "a comment"}


@pytest.fixture
def plant_file(tmp_path, monkeypatch):
    """write(**changes): the user module alsl_test_ident (the template with `changes`), imported afresh."""
    monkeypatch.syspath_prepend(str(tmp_path))
    name = "alsl_test_ident"

    def write(**changes):
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(PLANT.format(**{**DEFAULTS, **changes})))
        sys.modules.pop(name, None)
        importlib.invalidate_caches()
        return f"plant.target={name}:Breeze"

    yield write
    sys.modules.pop(name, None)


def _cfg(target, *extra):
    return online_config("plant=custom", target, "scenario=uav3", "method=no_memory", *extra)


@pytest.mark.kernel_free
def test_an_explicit_default_is_the_default(plant_file):
    target = plant_file()
    plain, explicit = _cfg(target), _cfg(target, "+plant.cx=0.2")
    assert plant_signature(plain.plant) == plant_signature(explicit.plant)   # was: refused, exit 3
    assert config_hash(plain) == config_hash(explicit)
    other = _cfg(target, "+plant.cx=0.3")
    assert plant_signature(other.plant)["cx"] == 0.3 and config_hash(other) != config_hash(plain)


@pytest.mark.kernel_free
@pytest.mark.parametrize(("change", "differs"), [({"cx": "0.9"}, ["plant.cx: 0.2 in the bank, 0.9 here"]),
                                                 ({"gust": "np.cos(x)"}, []), ({"gain": "0.7"}, [])],
                         ids=["default", "helper", "constant"])
def test_an_edit_of_the_plant_s_code_is_its_identity(plant_file, change, differs):
    before = _cfg(plant_file())
    after = _cfg(plant_file(**change))
    a, b = plant_signature(before.plant), plant_signature(after.plant)
    assert a[CODE_KEY] != b[CODE_KEY] and a != b   # was: the same signature (the override keys), exit 0
    assert config_hash(before) != config_hash(after)   # offline.resume trains again
    said = _plant_difference(a, b, "in the bank", "here")
    for needle in [*differs, "the code of alsl_test_ident:Breeze"]:
        assert needle in said, said


@pytest.mark.kernel_free
def test_a_refusal_adds_the_difference_only_where_the_plants_read_the_same(plant_file):
    from alsl_cli.pipeline.stages import _unseen_difference

    uav = plant_signature(online_config("plant=planar_uav", "scenario=uav3").plant)
    di = plant_signature(online_config("plant=double_integrator", "scenario=uav3").plant)
    assert _unseen_difference(uav, di, "in the bank", "here") == ""   # "plant=planar_uav (...)" says it
    low = plant_signature(_cfg(plant_file()).plant)
    high = plant_signature(_cfg(plant_file(cx="0.9")).plant)
    said = _unseen_difference(low, high, "in the bank", "here")
    assert said.startswith(" (plant.cx: 0.2 in the bank, 0.9 here; the code of alsl_test_ident:Breeze")


@pytest.mark.kernel_free
def test_using_a_plant_leaves_its_identity_as_it_was(plant_file):
    """A run checks a user plant through a copy of it (numpy_engine.checked_plant: copy.copy, which caches
    __slotnames__ on the class): the digest after that is the one before, so a bank built in the process that
    validated its first task does not find the second task's plant changed (it did: exit 3 on the example plant)."""
    import copy

    from alsl_cli.engine.numpy_engine import checked_plant

    plant_file()
    cls = sys.modules.get("alsl_test_ident") or importlib.import_module("alsl_test_ident")
    before = code_digest(cls.Breeze)
    checked = checked_plant(cls.Breeze())
    copy.copy(checked)
    assert "__slotnames__" in vars(cls.Breeze)   # what the copy wrote on the class
    assert code_digest(cls.Breeze) == before


@pytest.mark.kernel_free
def test_the_bank_recipe_names_a_user_plant_in_both_commands(plant_file):
    """A refusal's recipe builds the user plant's bank as build-task-bank accepts one: named in its command
    (alsl imports no module a task.h5 names), parameters included; a built-in plant's bank command names none."""
    import shlex

    from alsl_cli.pipeline.stages import bank_recipe

    said = bank_recipe(_cfg(plant_file(), "+plant.cx=0.3"))
    train, bank = (shlex.split(part.strip("`, ")) for part in said.split("`")[1::2][:2])
    for command in (train, bank):
        assert "++plant.target=alsl_test_ident:Breeze" in command and "++plant.cx=0.3" in command, command
    assert "plant=custom" in train and "+plant=custom" in bank   # without it: refused, no module named
    builtin = bank_recipe(online_config("plant=planar_uav", "scenario=uav3", "method=no_memory"))
    assert "plant" not in builtin.split("`")[3]


@pytest.mark.kernel_free
def test_comments_and_docstrings_do_not_count(plant_file):
    a = plant_signature(_cfg(plant_file()).plant)
    b = plant_signature(_cfg(plant_file(comment="another comment")).plant)
    assert a == b
    # the same in another process: no addresses, no set order in the digest
    import subprocess

    probe = subprocess.run([sys.executable, "-c", "import sys, alsl_test_ident as m; "
                            "from alsl_cli.model.identity import code_digest; print(code_digest(m.Breeze))"],
                           capture_output=True, text=True, check=True, env={**__import__("os").environ,
                                                                            "PYTHONPATH": sys.path[0]})
    assert probe.stdout.strip() == a[CODE_KEY] == code_digest(sys.modules["alsl_test_ident"].Breeze)


@pytest.mark.kernel_free
def test_a_plant_installed_as_a_package_is_still_followed(plant_file, tmp_path, monkeypatch):
    from alsl_cli.model import identity

    monkeypatch.setattr(identity, "_LIBRARY_PATHS", (str(tmp_path) + "/",))   # as if pip had installed it
    plant_file()
    assert identity._library("alsl_test_ident")
    a = code_digest(importlib.import_module("alsl_test_ident").Breeze)
    plant_file(gust="np.cos(x)")
    assert code_digest(importlib.import_module("alsl_test_ident").Breeze) != a


@pytest.mark.kernel_free
def test_a_built_in_plant_s_signature_is_its_config_as_before():
    sig = plant_signature(online_config("plant=double_integrator", "scenario=uav3").plant)
    assert sig == {"name": "double_integrator", "wind": [0.0, 0.0], "A": None, "B": None, "target": None,
                   "drag": 0.3, "lookahead": 0.5}


CONTRACT = '''
from dataclasses import dataclass

import numpy as np

from alsl_cli.model.plants import Plant


@dataclass(frozen=True)
class Base(Plant):
    n: int = 2
    m: int = 2

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        return np.broadcast_to(np.eye(2), np.shape(x)[:-1] + (2, 2))


class Complex(Base):
    def f(self, x):
        return np.asarray(x) * (1 + 1j)


class Integer(Base):
    def f(self, x):
        return np.zeros(np.shape(x), dtype=int)


class Objects(Base):
    def f(self, x):
        return np.zeros(np.shape(x), dtype=object)


class OneOnly(Base):
    def f(self, x):
        return np.squeeze(np.zeros(np.shape(x)))   # a batch of one loses its batch axis


class SevenWrong(Base):
    def g(self, x):
        x = np.asarray(x)
        return np.zeros(x.shape[:-1] + ((2, 2) if x.ndim == 1 or x.shape[0] < 5 else (2, 1)))
'''


@pytest.fixture
def contract(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "alsl_test_contract.py").write_text(CONTRACT)
    sys.modules.pop("alsl_test_contract", None)
    yield "alsl_test_contract"
    sys.modules.pop("alsl_test_contract", None)


@pytest.mark.kernel_free
@pytest.mark.parametrize(("cls", "said"), [
    ("Complex", "Complex.f(x) returns complex128 values; expected real floats"),
    ("Integer", "Integer.f(x) returns int64 values"),
    ("Objects", "Objects.f(x) returns object values"),
    ("OneOnly", "OneOnly.f(a batch of 1 state) has shape (2,); expected (1, 2)"),
    ("SevenWrong", "SevenWrong.g(a batch of 7 states) has shape (7, 2, 1); expected (7, 2, 2)"),
])
def test_the_contract_check_covers_dtype_and_batch_sizes(contract, cls, said):
    with pytest.raises(PlantError) as err:   # was: accepted, then exit 70 mid-run
        load_plant(f"{contract}:{cls}")
    assert said in str(err.value)
    load_plant(f"{contract}:Base")


@pytest.mark.kernel_free
def test_a_complex_f_is_one_config_line_naming_plant_target(contract, tmp_path):
    from conftest import invoke

    proc = invoke("check-config", "online-run", "plant=custom", f"plant.target={contract}:Complex", "scenario=uav3",
                  f"store.root={tmp_path}")
    error_line(proc, "check-config", f"plant.target='{contract}:Complex'", "Complex.f(x) returns complex128")


@pytest.mark.slow
def test_an_edited_plant_is_noticed_by_resume_banks_and_runs(plant_file, tmp_path):
    """The whole story of the issue: edit cx after banking; the run refuses, naming plant.cx; resume trains."""
    from conftest import _workspace

    w = _workspace(tmp_path / "w")
    target = plant_file()
    common = ("plant=custom", target, "progress=false")
    for task in ("task01", "task08"):   # the numpy engine: its helper gust is plain Python (no compiled f)
        trained = w.here("offline-train", f"task={task}", *SHORT_TASK, *common, "offline.engine=numpy")
        assert trained.returncode == 0, trained.stderr
    # the bank builds a user plant only as its command names it (a task.h5 naming a module imports nothing)
    banked = w.here("build-task-bank", "bank.tasks=[task01,task08]", "bank.frozen_test=false", "progress=false",
                    "+plant=custom", target)
    assert banked.returncode == 0, banked.stderr
    target = plant_file(cx="0.9")
    run = w.here("online-run", "method=alsl", *SHORT_RUN, *common, "run.engine=numpy")   # was: exit 0 (cx = 0.2)
    error_line(run, "online-run", "bank.h5", "plant.cx: 0.2 in the bank, 0.9 here", code=3)
    bank = w.here("build-task-bank", "bank.tasks=[task01,task08]", "bank.frozen_test=false", "progress=false",
                  "bank.overwrite=true", "+plant=custom", target)
    error_line(bank, "build-task-bank", "task01/task.h5: its plant has changed since it was trained",
               "plant.cx: 0.2 then, 0.9 now", code=3)
    resumed = w.here("offline-train", "task=task01", *SHORT_TASK, *common, "offline.engine=numpy",
                     "offline.resume=true")
    assert resumed.returncode == 0 and "skipped" not in resumed.stdout   # was: skipped as "same config"
    from alsl_cli.pipeline.artifacts import read_artifact

    art = read_artifact(w.root / "offline" / "task01" / "task.h5", "alsl.task")
    assert json.loads(art.attrs["plant_signature"])["cx"] == 0.9
    assert np.isfinite(art["critic/weights"]).all()
    # a user plant's task from before tasks recorded their plant: nothing to check it against, refused
    from conftest import edited

    with edited(w.root / "offline" / "task08" / "task.h5") as f:
        del f.attrs["plant_signature"]
    old = w.here("build-task-bank", "bank.tasks=[task01,task08]", "bank.frozen_test=false", "progress=false",
                 "bank.overwrite=true", "+plant=custom", target)
    error_line(old, "build-task-bank", "task08/task.h5: trained before alsl recorded a user plant's code", code=3)
