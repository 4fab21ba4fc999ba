"""The layers as folders, imports pointing down only (issue 13): every import of every module, module level or
inside a function, parsed from the source and checked against the layer it lives in."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.kernel_free   # reads source files only

PACKAGE = Path(__file__).resolve().parents[1] / "alsl_cli"
ORDER = ("model", "engine", "pipeline", "reports", "cli")   # each layer may import the ones before it
# third-party packages a layer must not import (what sits above the math: configs, files, figures, terminals)
ABOVE_THE_MATH = {"pydantic", "hydra", "omegaconf", "h5py", "matplotlib", "rich", "typer", "yaml", "submitit"}
FORBIDDEN = {"model": ABOVE_THE_MATH, "engine": ABOVE_THE_MATH,
             "pipeline": {"matplotlib", "rich", "typer"}, "reports": {"typer", "rich"}, "cli": set()}


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in the file; relative imports resolved against its package."""
    tree = ast.parse(path.read_text(), str(path))
    package = ["alsl_cli", *path.relative_to(PACKAGE).parent.parts]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            if node.module is None:   # from . import a, b: each name may be a module
                found += [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, module))
    return found


def layer_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "alsl_cli" and parts[1] in ORDER else None


def violations(path: Path) -> list[str]:
    own = path.relative_to(PACKAGE).parts[0]
    if own not in ORDER:
        return []
    bad = []
    for line, module in imports(path):
        top, target = module.split(".")[0], layer_of(module)
        if top in FORBIDDEN[own]:
            bad.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({own}) imports {module}")
        if target is not None and ORDER.index(target) > ORDER.index(own):
            bad.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({own}) imports {module} ({target} is above it)")
    return bad


def test_every_module_lives_in_a_layer():
    loose = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"modules outside the layer folders: {loose}"
    assert sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()) == sorted(ORDER)


def test_imports_point_down_only():
    bad = [v for path in sorted(PACKAGE.rglob("*.py")) for v in violations(path)]
    assert bad == [], "\n".join(bad)


def test_the_check_catches_an_upward_import(tmp_path, monkeypatch):
    """The contract test itself fails on a violation: a model module importing pydantic and the pipeline, an
    engine module importing reports through a relative import."""
    pkg = tmp_path / "alsl_cli"
    (pkg / "model").mkdir(parents=True)
    (pkg / "engine").mkdir()
    (pkg / "model" / "bad.py").write_text("import numpy\n\ndef f():\n    import pydantic\n"
                                          "    from alsl_cli.pipeline import config\n")
    (pkg / "engine" / "worse.py").write_text("from ..reports import document\nfrom ..model import bad\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", pkg)
    found = violations(pkg / "model" / "bad.py") + violations(pkg / "engine" / "worse.py")
    assert len(found) == 3, found
    assert any("imports pydantic" in v for v in found)
    assert any("alsl_cli.pipeline" in v and "above" in v for v in found)
    assert any("alsl_cli.reports" in v and "engine" in v for v in found)


# ------------------------------------------------------------------ docstrings as a contract (issue 13, item 5)
ROOT = PACKAGE.parent
CONTRACT = ("model", "engine", "pipeline")   # the layers whose public functions and classes must carry numpydoc docstrings


def _ruff(*args: str, cwd: Path = ROOT):
    import shutil
    import subprocess
    import sys

    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (pip install -e '.[dev]')")
    return subprocess.run([ruff, "check", "--no-cache", "--output-format", "concise", *args], cwd=cwd,
                          capture_output=True, text=True)


def test_the_docstring_rules_cover_the_contract_layers():
    import tomllib

    lint = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["ruff"]["lint"]
    assert "D" in lint["select"] and lint["pydocstyle"]["convention"] == "numpy"
    exempt = [pattern for pattern, rules in lint.get("per-file-ignores", {}).items() if "D" in rules]
    for layer in CONTRACT:
        assert not [p for p in exempt if p.startswith(f"alsl_cli/{layer}")], f"{layer}/ is exempt from the D rules"


def test_public_functions_and_classes_of_the_contract_layers_have_numpydoc_docstrings():
    done = _ruff(*(f"alsl_cli/{layer}" for layer in CONTRACT))   # the rules and exceptions of pyproject.toml
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_docstring_check_catches_an_undocumented_function(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text('"""A module."""\n\n\ndef public(x):\n    return x\n\n\ndef two(x):\n    """One line\n    and more."""\n')
    done = _ruff("--config", str(ROOT / "pyproject.toml"), str(bad), cwd=tmp_path)
    assert done.returncode == 1 and "D103" in done.stdout and "D205" in done.stdout, done.stdout
