"""Typed, documented dataclass configurations with strict loading and named presets.

Every configurable object in dlp3d is a ``@dataclass`` whose fields carry their documentation in
``field(metadata={"doc": ...})`` (or a trailing comment mirrored in the class docstring). Configs are loaded
with :func:`from_dict`, which rejects unknown keys and ill-typed values *naming the field*, so a typo in a
JSON/YAML file or on the command line never silently does nothing.

    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Opt(Config):
    ...     lr: float = doc(8e-5, "Adam learning rate")
    >>> from_dict(Opt, {"lr": "fast"})
    Traceback (most recent call last):
    ...
    dlp3d.core.config.ConfigError: Opt.lr: expected float, got str ('fast')
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
import typing
import warnings
from collections.abc import Iterable
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

T = TypeVar("T")

__all__ = [
    "Config",
    "ConfigError",
    "ConfigRenamedWarning",
    "doc",
    "from_dict",
    "to_dict",
    "config_hash",
    "compat_values",
    "renamed_fields",
    "former_names",
    "upgrade_dict",
    "flatten_config",
    "config_diff",
    "apply_overrides",
    "upgrade_override",
    "describe",
]


class ConfigError(ValueError):
    """A configuration value is unknown, missing or of the wrong type. The message names the field."""


class ConfigRenamedWarning(UserWarning):
    """A saved config used a field's former name; it was read under the current name."""


_NO_COMPAT = object()


def doc(
    default: Any,
    text: str,
    *,
    factory: bool = False,
    compat: Any = _NO_COMPAT,
    renamed_from: str | tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field with a default and its documentation.

    ``factory=True`` treats ``default`` as a zero-argument callable (for lists/dicts/nested configs).
    ``compat``: for a field added after configs were already hashed — the value that reproduces the behaviour
    from before the field existed. A config holding that value hashes as if the field were absent
    (:func:`config_hash`), and comparisons with records that lack the field treat it as that value
    (:func:`config_diff` with ``compat=``), so adding the field leaves every existing checkpoint and result
    valid; any other value is a new config.
    ``renamed_from``: the field's name when configs were first hashed — a name, or a tuple of names for a
    tuple field that merged former scalar fields (its items are their values, in order). Saved configs with
    the former name(s) still load (:func:`from_dict` maps them, with a :class:`ConfigRenamedWarning`), an
    override with a former name is an error naming the new one (:func:`apply_overrides`), and
    :func:`config_hash` hashes the field under its former name(s), so renaming a field leaves every hash,
    checkpoint folder and result valid. Stored dicts are compared after :func:`upgrade_dict`.
    """
    meta: dict[str, Any] = {"doc": text}
    if compat is not _NO_COMPAT:
        meta["compat"] = compat
    if renamed_from is not None:
        meta["renamed_from"] = renamed_from
    if factory:
        return field(default_factory=default, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class Config:
    """Base class: adds ``to_dict``/``from_dict``/``hash`` helpers to dataclass configs."""

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any]) -> T:
        return from_dict(cls, data)

    def hash(self, n: int = 12) -> str:
        return config_hash(self, n)

    def replace(self: T, **changes: Any) -> T:
        return from_dict(type(self), {**to_dict(self), **changes})


def to_dict(cfg: Any) -> Any:
    """Recursively converts a dataclass config into JSON-serialisable builtins."""
    if is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {str(k): to_dict(v) for k, v in cfg.items()}
    return cfg


def config_hash(cfg: Any, n: int = 12, exclude: Iterable[str] = ()) -> str:
    """Stable short hash of a config's canonical JSON (sorted keys); fields at their ``compat`` value are
    left out, so a field added later does not change the hash of configs that keep the old behaviour, and
    renamed fields are written under their former names (``renamed_from``), so a rename changes no hash.
    ``exclude``: dotted keys (current names) left out as well (e.g. fields that do not change what a run
    computes)."""
    d = to_dict(cfg)

    def parent(key: str) -> tuple[dict | None, str]:
        """(the dict holding ``key``'s leaf, or None where the path is absent; the leaf name)"""
        *path, leaf = key.split(".")
        node: Any = d
        for part in path:
            node = node.get(part) if isinstance(node, dict) else None
        return (node if isinstance(node, dict) and leaf in node else None), leaf

    for key, value in compat_values(cfg).items():
        node, leaf = parent(key)
        if node is not None and node[leaf] == value:
            del node[leaf]
    for key in exclude:
        node, leaf = parent(key)
        if node is not None:
            del node[leaf]
    for key, former in reversed(renamed_fields(cfg).items()):  # children before a renamed parent
        node, leaf = parent(key)
        if node is not None:
            _write_former(node, leaf, former)
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:n]


def compat_values(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """``{dotted key: compat value}`` of every field of ``cfg`` (recursively) declared with ``compat``."""
    out: dict[str, Any] = {}
    if is_dataclass(cfg) and not isinstance(cfg, type):
        for f in fields(cfg):
            if "compat" in f.metadata:
                out[prefix + f.name] = to_dict(f.metadata["compat"])
            out.update(compat_values(getattr(cfg, f.name), f"{prefix}{f.name}."))
    return out


def renamed_fields(cfg: Any, prefix: str = "") -> dict[str, str | tuple[str, ...]]:
    """``{dotted key: former name(s)}`` of every field of ``cfg`` (recursively) declared with
    ``renamed_from``; the former names are leaf names in the same parent (a tuple: a merged tuple field)."""
    out: dict[str, str | tuple[str, ...]] = {}
    if is_dataclass(cfg) and not isinstance(cfg, type):
        for f in fields(cfg):
            if "renamed_from" in f.metadata:
                out[prefix + f.name] = f.metadata["renamed_from"]
            out.update(renamed_fields(getattr(cfg, f.name), f"{prefix}{f.name}."))
    return out


def _write_former(node: dict[str, Any], key: str, former: str | tuple[str, ...], prefix: str = "") -> None:
    """Moves ``node[key]`` to ``prefix`` + its former name (a merged tuple back into its former fields)."""
    value = node.pop(key)
    if isinstance(former, str):
        node[prefix + former] = value
    else:
        node.update(zip((prefix + n for n in former), value, strict=True))


def former_names(flat: dict[str, Any], renamed: dict[str, str | tuple[str, ...]]) -> dict[str, Any]:
    """A flattened config dict (:func:`flatten_config`, current names) with every field of ``renamed``
    (:func:`renamed_fields`) written under its former name(s), as :func:`config_hash` writes them: for
    keys over config dicts that must not change when a field is renamed."""
    out = dict(flat)
    for key, former in renamed.items():
        if key in out:
            _write_former(out, key, former, key[: key.rfind(".") + 1])
    return out


def _read_former(cls: type, data: dict[str, Any], where: str, warn: bool) -> dict[str, Any]:
    """``data`` (a mapping for ``cls``) with the former names of ``cls``'s renamed fields mapped to the
    current ones; a merged tuple field takes its items from the former fields (an absent one: the item of
    the field's default). Both a former and the current name given is a :class:`ConfigError`."""
    out = dict(data)
    for f in fields(cls):
        former = f.metadata.get("renamed_from")
        names = (former,) if isinstance(former, str) else tuple(former or ())
        given = [n for n in names if n in out]
        if not given:
            continue
        if f.name in out:
            raise ConfigError(f"{where}: both {given[0]!r} (the former name) and {f.name!r} are given")
        if warn:
            old = "/".join(f"{where}.{n}" for n in given)
            warnings.warn(
                f"{old} was renamed to {f.name}; reading it as {f.name}", ConfigRenamedWarning, stacklevel=4
            )
        if isinstance(former, str):
            out[f.name] = out.pop(former)
            continue
        default = f.default if f.default is not MISSING else None
        if default is None and len(given) < len(names):
            raise ConfigError(f"{where}: {f.name} needs all of its former fields {list(names)}")
        out[f.name] = [out.pop(n) if n in out else default[i] for i, n in enumerate(names)]
    return out


def upgrade_dict(cfg: Any, data: Any) -> Any:
    """A stored config dict (a result's, checkpoint's or manifest's) with every former field name mapped to
    the current one, following the nested configs of ``cfg`` — an instance (its actual values, so
    ``RunConfig.model`` is read as its model's class) or a config class — so that it compares with
    ``to_dict(cfg)`` under :func:`config_diff`. Silent (loading warns, comparing does not)."""
    cls = cfg if isinstance(cfg, type) else type(cfg)
    if not is_dataclass(cls) or not isinstance(data, dict):
        return data
    out = _read_former(cls, data, cls.__name__, warn=False)
    hints = get_type_hints(cls) if isinstance(cfg, type) else {}
    for f in fields(cls):
        if f.name in out:
            sub = hints.get(f.name) if isinstance(cfg, type) else getattr(cfg, f.name)
            out[f.name] = upgrade_dict(sub, out[f.name])
    return out


def flatten_config(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested config dict → ``{"train.steps": 100, ...}``; ``*.options`` dicts and empty dicts stay leaves."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and not key.endswith("options"):
            out.update(flatten_config(v, key + "."))
        else:
            out[key] = v
    return out


def config_diff(
    a: dict[str, Any],
    b: dict[str, Any],
    ignore: frozenset[str] = frozenset(),
    compat: dict[str, Any] | None = None,
) -> dict[str, tuple[Any, Any]]:
    """``{dotted key: (value in a, value in b)}`` for every field (not in ``ignore``) where the two nested
    config dicts differ, in key order; a field missing on one side has the value None there, or its value
    in ``compat`` (:func:`compat_values`: a field added later is missing from older records)."""
    fa, fb = flatten_config(a), flatten_config(b)
    compat = compat or {}
    keys = sorted((set(fa) | set(fb)) - ignore)
    return {
        k: (fa.get(k, compat.get(k)), fb.get(k, compat.get(k)))
        for k in keys
        if fa.get(k, compat.get(k)) != fb.get(k, compat.get(k))
    }


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = get_origin(tp)
    args = get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:  # try the next member of the union
                errors.append(str(e))
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {type(value).__name__} ({value!r})")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: expected one of {list(args)}, got {value!r}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} ({value!r})")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        inner = args[0] if args else Any
        out = [_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        kt, vt = args if args else (Any, Any)
        return {_coerce(k, kt, where): _coerce(v, vt, f"{where}.{k}") for k, v in value.items()}
    if isinstance(tp, type) and is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {type(value).__name__}")
        return _from_dict(tp, value, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{where}: expected bool, got {type(value).__name__} ({value!r})")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected int, got bool ({value!r})")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected int, got {type(value).__name__} ({value!r})")
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected float, got bool ({value!r})")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected float, got {type(value).__name__} ({value!r})")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected str, got {type(value).__name__} ({value!r})")
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise ConfigError(f"{where}: expected {tp.__name__}, got {type(value).__name__} ({value!r})")
    return value


def _from_dict(cls: type[T], data: dict[str, Any], where: str) -> T:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    data = _read_former(cls, data, where, warn=True)
    hints = get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.init}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; valid fields are {sorted(known)}")
    kwargs = {}
    for name, f in known.items():
        if name in data:
            kwargs[name] = _coerce(data[name], hints[name], f"{where}.{name}")
        elif f.default is MISSING and f.default_factory is MISSING:
            raise ConfigError(f"{where}.{name}: required field is missing")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Builds ``cls`` from a mapping, strictly: unknown keys and wrong types raise :class:`ConfigError`.

    If the config defines ``validate(self)``, it is called after construction (raise ConfigError there).
    """
    return _from_dict(cls, data, cls.__name__)


def apply_overrides(cfg: T, overrides: list[str]) -> T:
    """Applies ``key.sub=value`` strings (values parsed as JSON when possible) and re-validates. A key with
    a field's former name (``renamed_from``) is an error naming the current one."""
    data = to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node, dict) or p not in node:
                raise ConfigError(f"override {key!r}: no field {p!r} in {type(cfg).__name__}")
            node = node[p]
        if not isinstance(node, dict) or parts[-1] not in node:
            _reject_former_name(cfg, parts)
            raise ConfigError(f"override {key!r}: unknown field {parts[-1]!r}")
        node[parts[-1]] = value
    return from_dict(type(cfg), data)


def _reject_former_name(cfg: Any, parts: list[str]) -> None:
    """Raises a :class:`ConfigError` naming the current field where ``parts`` ends in a former name: on the
    command line an old name is an error, not a silent mapping (saved configs are mapped on load)."""
    for key, former in renamed_fields(cfg).items():
        path, leaf = key.rsplit(".", 1) if "." in key else ("", key)
        names = (former,) if isinstance(former, str) else former
        if ".".join(parts[:-1]) == path and parts[-1] in names:
            at = f"{path}." if path else ""
            item = "" if isinstance(former, str) else f" (item {names.index(parts[-1])} of the tuple)"
            raise ConfigError(f"{at}{parts[-1]} was renamed to {at}{leaf}{item}")


def upgrade_override(cfg: Any, item: str) -> str:
    """A recorded ``key=value`` override (a result file's, written before a rename) with a field's former
    name replaced by the current one, so the command it reproduces still runs; others are returned as they
    are (so is one item of a merged tuple field: applying it names the new field)."""
    key, sep, value = item.partition("=")
    for current, former in renamed_fields(cfg).items():
        if isinstance(former, str) and key == current[: current.rfind(".") + 1] + former:
            return f"{current}{sep}{value}"
    return item


def describe(cls: type, indent: str = "") -> str:
    """Human-readable listing of a config's fields, defaults and docs (used by ``--help``)."""
    lines = []
    hints = get_type_hints(cls)
    for f in fields(cls):
        default = (
            f.default
            if f.default is not MISSING
            else (f.default_factory() if f.default_factory is not MISSING else "<required>")
        )
        tp = hints.get(f.name)
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            lines.append(f"{indent}{f.name}: {tp.__name__}  {f.metadata.get('doc', '')}")
            lines.append(describe(tp, indent + "  "))
        else:
            lines.append(f"{indent}{f.name} = {default!r}  ({_type_name(tp)}) {f.metadata.get('doc', '')}")
    return "\n".join(lines)
