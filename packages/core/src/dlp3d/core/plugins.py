"""Registration through entry points: the packages above core (and your own) declare what they register.

A package adds its registering module to an entry-point group in its ``pyproject.toml``::

    [project.entry-points."dlp3d.models"]
    mymodels = "mylab.models.register"     # importing it calls register_model(...)

    [project.entry-points."dlp3d.datasets"]
    myscenes = "mylab.data.register"       # importing it calls register_dataset(...)

    [project.entry-points."dlp3d.policies"]
    mypolicy = "mylab.policy"              # importing it calls register_policy(...)

(the suite's own packages do exactly this), and the core registries load every entry point of their group
the first time a name is looked up, so core never imports a package above it by name. Entry points are
package metadata: they exist once the package is installed (``pip install -e packages/<name>``, as
``scripts/bootstrap.sh`` does); a source tree that is only on ``PYTHONPATH`` registers nothing, and the
registries say so.
"""

from __future__ import annotations

from importlib.metadata import entry_points

__all__ = ["GROUPS", "load_plugins", "load_all_plugins", "plugin_names"]

#: the entry-point groups the core registries read
GROUPS = ("dlp3d.models", "dlp3d.datasets", "dlp3d.policies")

_LOADED: set[tuple[str, str]] = set()


def _installed(group: str) -> list:
    """The installed entry points of ``group``, sorted by name."""
    return sorted(entry_points(group=group), key=lambda e: e.name)


def plugin_names(group: str) -> list[str]:
    """``name = value`` of every installed entry point of ``group`` (sorted by name)."""
    return [f"{ep.name} = {ep.value}" for ep in _installed(group)]


def load_plugins(group: str) -> list[str]:
    """Imports (once per process) every installed entry point of ``group``; returns the names loaded now.

    A plugin that fails to import raises ``ImportError`` naming the entry point and its package, so a broken
    plugin is never silently missing from a registry."""
    if group not in GROUPS:
        raise ValueError(f"unknown entry-point group {group!r}; known: {', '.join(GROUPS)}")
    loaded = []
    for ep in _installed(group):
        key = (group, ep.value)
        if key in _LOADED:
            continue
        _LOADED.add(key)
        try:
            target = ep.load()  # the module, or its attribute for a "module:attr" value
        except Exception as e:
            dist = getattr(getattr(ep, "dist", None), "name", "?")
            raise ImportError(
                f"entry point {ep.name!r} = {ep.value!r} of group {group!r} (package {dist}) failed to "
                f"import: {type(e).__name__}: {e}"
            ) from e
        if callable(target) and ":" in ep.value:
            target()
        loaded.append(ep.name)
    return loaded


def load_all_plugins() -> None:
    """Loads every group (models, datasets, policies): what a command does before it resolves any name."""
    for group in GROUPS:
        load_plugins(group)


def missing_plugins_hint(group: str) -> str:
    """The sentence a registry appends when a name is unknown and no entry point of ``group`` is installed."""
    if plugin_names(group):
        return ""
    return (
        f" (no {group!r} entry points are installed: install the packages, e.g. `bash scripts/bootstrap.sh` "
        "or `pip install -e packages/core -e packages/baselines -e packages/policy -e packages/eval`)"
    )
