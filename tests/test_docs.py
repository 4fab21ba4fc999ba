"""The documentation refers to nothing outside the repository, and docs/THEORY.md names only switches that exist.

README.md and docs/*.md: every relative markdown link resolves to a file of the repository, no path climbs out of it
(`../`), and every module path they cite (`alsl_cli/....py`) exists. docs/THEORY.md: every `key=value` it names is
a key of the composed configs (a config group's value is one of its option files), a value of a key with fixed
choices is one of them, and every value it marks "(default)" is the value the stage configs compose to.
"""

from __future__ import annotations

import re
import typing

import pytest
from conftest import CONF, REPO
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from alsl_cli.pipeline.config import BankConfig, OfflineConfig, OnlineConfig

pytestmark = pytest.mark.kernel_free   # reads files and composes configs: never runs the numba kernel

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
THEORY = REPO / "docs" / "THEORY.md"
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)[^)]*\)")    # [text](target) and ![alt](target)
SPAN = re.compile(r"`([^`\n]+)`")
MODULE = re.compile(r"^alsl_cli/[\w/]+\.py$")
SWITCH = re.compile(r"^([a-z_][a-z0-9_]*(?:\.[a-z_][a-z0-9_]*)*)=(\S+)$")
DEFAULT = re.compile(r"\s+\(defaults?\b")   # after a span (or a comma-separated run of spans): its default
# the config groups: a `group=option` switch chooses conf/<group>/<option>.yaml
GROUPS = {p.name for p in CONF.iterdir() if p.is_dir() and p.name != "hydra"}
PRIMARY = ("online_run", "offline_train", "build_task_bank")   # where a default is looked up, in this order


def _targets(text: str) -> list[str]:
    """The link targets of a markdown text that are paths (not URLs, not anchors of the same page)."""
    return [t for t in LINK.findall(text) if "://" not in t and not t.startswith(("#", "mailto:"))]


def _tokens(text: str) -> list[str]:
    """The whitespace-separated tokens of every inline code span, trailing punctuation removed."""
    return [tok.rstrip(".,;:)") for span in SPAN.findall(text) for tok in span.split()]


def _dead_links(doc, root) -> list[str]:
    """The link targets of the markdown file `doc` that are not files under `root`."""
    dead = []
    for target in _targets(doc.read_text()):
        path = (doc.parent / target.split("#")[0]).resolve()
        if not path.is_relative_to(root.resolve()) or not path.exists():
            dead.append(target)
    return dead


def _outside(text: str) -> list[str]:
    """The paths a markdown text names (in code spans or links) that climb out of its folder tree (`../`)."""
    return [t for t in _tokens(text) + _targets(text) if t.startswith("../") or "/../" in t]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_links_resolve_inside_the_repository(doc):
    dead = _dead_links(doc, REPO)
    assert not dead, f"{doc.name} links paths that are not files of the repository: {dead}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_path_climbs_out_of_the_repository(doc):
    text = doc.read_text()
    assert not _outside(text), f"{doc.name} refers to paths outside the repository: {_outside(text)}"
    assert "shared/" not in text and "SPEC.md" not in text, f"{doc.name} refers to the project's notes outside it"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_module_paths_exist(doc):
    missing = [t for t in _tokens(doc.read_text()) if MODULE.match(t) and not (REPO / t).is_file()]
    assert not missing, f"{doc.name} cites modules that do not exist: {missing}"


def test_a_dead_link_and_an_outside_path_are_found(tmp_path):
    """The checks above see what they look for: a missing file, a file outside the tree, `../` in a code span."""
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "here.md").write_text("")
    (tmp_path / "outside.md").write_text("")   # exists, but not in the repository
    doc = root / "docs" / "a.md"
    doc.write_text("[ok](here.md#x), [gone](missing.md), [out](../../outside.md), `../shared/notes.md`, "
                   "[site](https://x.org), [anchor](#b), ![figure](here.md)")
    assert _dead_links(doc, root) == ["missing.md", "../../outside.md"]
    assert _outside(doc.read_text()) == ["../shared/notes.md", "../../outside.md"]


# ------------------------------------------------------------------ the switches docs/THEORY.md names
def _flat(data, prefix="") -> dict:
    """Dotted key -> value of a nested mapping (lists are values)."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        out[f"{prefix}{key}"] = value
    return out


@pytest.fixture(scope="module")
def composed() -> dict[str, dict]:
    """The flattened composed configs: each stage's defaults, and online_run with each plant (its own keys)."""
    out = {}
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        for name in PRIMARY:
            out[name] = _flat(OmegaConf.to_container(compose(config_name=name), resolve=True))
        for plant in sorted(p.stem for p in (CONF / "plant").glob("*.yaml")):
            cfg = compose(config_name="online_run", overrides=[f"plant={plant}"])
            out[f"plant={plant}"] = _flat(OmegaConf.to_container(cfg, resolve=True))
    return out


def _switches(text: str) -> list[tuple[str, str]]:
    """Every (key, value) a code span writes as key=value (`plant=custom plant.target=m:C` gives two)."""
    return [m.groups() for tok in _tokens(text) if (m := SWITCH.match(tok))]


def _defaults(text: str) -> list[tuple[str, str]]:
    """The (key, value) of each `key=value` span marked "(default)", or of a run `a=1`, `b=2` marked "(defaults)"."""
    spans = list(SPAN.finditer(text))
    marked, run = [], []
    for m, nxt in zip(spans, [*spans[1:], None], strict=True):
        run.append(m.group(1))
        if DEFAULT.match(text, m.end()):
            marked += run
            run = []
        elif nxt is None or not re.fullmatch(r",\s+", text[m.end():nxt.start()]):
            run = []
    return [sw.groups() for sw in map(SWITCH.match, marked) if sw]


def _parsed(value: str):
    """A switch's value as the config would hold it (YAML as OmegaConf reads it: 1.0e6 is a number)."""
    return OmegaConf.to_container(OmegaConf.create(f"v: {value}"))["v"]


def _choices(key: str) -> tuple | None:
    """The fixed choices of a key (its pydantic annotation's Literal), None for a key without them."""
    for model in (OnlineConfig, OfflineConfig, BankConfig):
        ann = model
        for part in key.split("."):
            fields = getattr(ann, "model_fields", None)
            if not fields or part not in fields:
                break
            ann = fields[part].annotation
            while typing.get_origin(ann) in (typing.Annotated, typing.Union, type(int | None)):
                ann = next(a for a in typing.get_args(ann) if a is not type(None))
        else:
            return typing.get_args(ann) if typing.get_origin(ann) is typing.Literal else None
    return None


def test_theory_names_switches_that_exist(composed):
    switches = _switches(THEORY.read_text())
    assert len(switches) > 80, "docs/THEORY.md names its switches as `key=value`"
    known = set().union(*composed.values())
    wrong = []
    for key, value in switches:
        if key in GROUPS:
            if value.startswith("_") or not (CONF / key / f"{value}.yaml").is_file():
                wrong.append(f"{key}={value}: no conf/{key}/{value}.yaml")
        elif key not in known:
            wrong.append(f"{key}={value}: no such key")
        elif (choices := _choices(key)) is not None and _parsed(value) not in choices:
            wrong.append(f"{key}={value}: not one of {choices}")
    assert not wrong, "docs/THEORY.md names switches that do not exist: " + "; ".join(wrong)


def test_theory_states_the_defaults_the_configs_compose_to(composed):
    marked = _defaults(THEORY.read_text())
    assert len(marked) > 40, "docs/THEORY.md marks the defaults it states"
    wrong = []
    for key, value in marked:
        lookup = f"{key}.name" if key in GROUPS else key
        stage = next((composed[s] for s in PRIMARY if lookup in composed[s]), None)
        if stage is None:
            wrong.append(f"{key}: in no stage config")
        elif stage[lookup] != _parsed(value):
            wrong.append(f"{key}={value}, but the configs compose to {stage[lookup]!r}")
    assert not wrong, "docs/THEORY.md states defaults the configs do not have: " + "; ".join(wrong)


def test_a_wrong_switch_and_a_wrong_default_are_found(composed):
    """The checks above see a misspelt key, a value outside a key's choices and a default that is not one."""
    text = "`critic.norm_powr=2` and `critic.floor_form=eigne`; `critic.norm_power=3` (default)."
    assert _switches(text) == [("critic.norm_powr", "2"), ("critic.floor_form", "eigne"), ("critic.norm_power", "3")]
    known = set().union(*composed.values())
    assert "critic.norm_powr" not in known and "critic.norm_power" in known
    assert "eigne" not in _choices("critic.floor_form") and "eigen" in _choices("critic.floor_form")
    assert _defaults(text + " `a=1`, `b=2`\n(defaults); `c=3`, then `d=4` (default)") == [
        ("critic.norm_power", "3"), ("a", "1"), ("b", "2"), ("d", "4")]
    assert composed["online_run"]["critic.norm_power"] != _parsed("3")
    assert _parsed("1.0e6") == 1.0e6 and _parsed("null") is None
