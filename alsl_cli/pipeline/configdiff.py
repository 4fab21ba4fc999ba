"""What differs between two resolved configs: the keys that make two runs, tasks or banks different experiments.

Used where a stage would replace an artifact (a complete run of another config is not replaced without
``run.overwrite=true``) and where reports group runs (runs of one scenario and method that differ in any other
key are different configurations, never seeds of one).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["NOT_COMPUTED", "NOT_EXPERIMENT", "leaves", "experiment", "config_changes", "describe_changes"]

# Keys that do not change what is computed: where it is stored, what is shown, the permissions to replace or
# resume, the step budget, the name of the folder. A stage refuses to replace an artifact of another config
# that differs in any other key (the seed included).
NOT_COMPUTED = ("store.root", "progress", "allow_failed_jobs", "max_steps", "run.overwrite", "run.name",
                "offline.overwrite", "offline.resume", "bank.overwrite", "run.fail_on_collision")
# ... and the seed: the repetitions a report averages over (runs that differ only in these share a row).
NOT_EXPERIMENT = (*NOT_COMPUTED, "seed")


def leaves(value: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    """(dotted key, value) of every leaf of a nested mapping; a list is one leaf."""
    for key, item in value.items():
        name = f"{prefix}{key}"
        if isinstance(item, Mapping) and item:
            yield from leaves(item, f"{name}.")
        else:
            yield name, item


def experiment(config: Mapping[str, Any], ignore: Iterable[str] = NOT_EXPERIMENT) -> dict[str, Any]:
    """The flattened config without the keys in `ignore` (and without Hydra's node)."""
    skip = set(ignore)
    return {k: v for k, v in leaves({k: v for k, v in config.items() if k != "hydra"}) if k not in skip}


def config_changes(old: Mapping[str, Any], new: Mapping[str, Any],
                   ignore: Iterable[str] = NOT_COMPUTED) -> list[tuple[str, Any, Any]]:
    """(key, old value, new value) of every experiment key that differs; a key one side lacks is None there."""
    a, b = experiment(old, ignore), experiment(new, ignore)
    return [(k, a.get(k), b.get(k)) for k in dict.fromkeys([*a, *b]) if a.get(k) != b.get(k)]


def describe_changes(changes: list[tuple[str, Any, Any]], most: int = 3) -> str:
    """`key: old -> new` of the first `most` changes, and how many more."""
    text = "; ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in changes[:most])
    return text + (f"; and {len(changes) - most} more" if len(changes) > most else "")
