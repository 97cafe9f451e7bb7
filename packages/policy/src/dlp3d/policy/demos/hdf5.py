"""Demonstrations in robomimic's HDF5 layout — the format of the official MimicGen datasets.

Layout (what robomimic and MimicGen write, and what :func:`write_demos` writes)::

    data/                       attrs: env_args (JSON: env_name, env_version, type, env_kwargs), total
      demo_N/                   attrs: num_samples, model_file (the MuJoCo XML of the episode)
        actions   [T, A]        float
        states    [T, S]        float64 flattened simulator state (time, qpos, qvel) *before* actions[t]
        rewards   [T]           float
        dones     [T]           int (1 at the last step)
        obs/<key> [T, ...]      low-dimensional observations at states[t]
    mask/<split>                demo names of a split (bytes), e.g. train / valid

Reading never trusts a file: a truncated or corrupt file (h5py raises ``OSError``), a missing group/dataset or
inconsistent lengths raise :class:`dlp3d.core.io.CorruptFileError` naming the path and the problem.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dlp3d.core.io import CorruptFileError, atomic_write

__all__ = ["Demo", "DemoFile", "write_demos", "open_demos", "demo_sort_key"]


@dataclass
class Demo:
    """One demonstration (arrays indexed by step ``t``, ``T`` steps).

    Attributes:
        name: ``demo_N``. actions ``[T, A]``. states ``[T, S]``. rewards ``[T]``. dones ``[T]``.
        obs: ``{key: [T, ...]}`` low-dimensional observations. model_file: MuJoCo XML (may be empty).
        attrs: the demo group's other attributes (e.g. ``seed``).
    """

    name: str
    actions: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    obs: dict[str, np.ndarray] = field(default_factory=dict)
    model_file: str = ""
    attrs: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def demo_sort_key(name: str) -> tuple[int, str]:
    m = re.fullmatch(r"demo_(\d+)", name)
    return (int(m.group(1)) if m else 1 << 30, name)


def _attr_str(v: Any) -> str:
    return v.decode("utf-8") if isinstance(v, bytes) else str(v)


def write_demos(
    path: str | os.PathLike,
    demos: list[Demo],
    env_args: dict,
    masks: dict[str, list[str]] | None = None,
    attrs: dict[str, Any] | None = None,
) -> Path:
    """Writes ``demos`` atomically to ``path`` in robomimic's layout (``gzip`` compressed datasets)."""
    path = Path(path)
    for d in demos:
        T = len(d)
        for key, arr in [("states", d.states), ("rewards", d.rewards), ("dones", d.dones)] + [
            (f"obs/{k}", v) for k, v in d.obs.items()
        ]:
            if arr.shape[0] != T:
                raise ValueError(f"demo {d.name}: {key} has {arr.shape[0]} steps, actions have {T}")
    # h5py reads back from the file object while writing (e.g. when creating groups late): open it w+b
    with atomic_write(path, "w+b") as f, h5py.File(f, "w") as h:
        g = h.create_group("data")
        g.attrs["env_args"] = json.dumps(env_args)
        g.attrs["total"] = int(sum(len(d) for d in demos))
        for k, v in (attrs or {}).items():
            g.attrs[k] = v if not isinstance(v, (dict, list)) else json.dumps(v)
        for d in demos:
            dg = g.create_group(d.name)
            dg.attrs["num_samples"] = len(d)
            dg.attrs["model_file"] = d.model_file
            for k, v in d.attrs.items():
                dg.attrs[k] = v
            dg.create_dataset("actions", data=np.asarray(d.actions), compression="gzip")
            dg.create_dataset("states", data=np.asarray(d.states, dtype=np.float64), compression="gzip")
            dg.create_dataset("rewards", data=np.asarray(d.rewards, dtype=np.float64))
            dg.create_dataset("dones", data=np.asarray(d.dones, dtype=np.int64))
            og = dg.create_group("obs")
            for k, v in d.obs.items():
                og.create_dataset(k, data=np.asarray(v), compression="gzip")
        if masks:
            mg = h.create_group("mask")
            for split, names in masks.items():
                mg.create_dataset(split, data=np.array([n.encode("utf-8") for n in names], dtype="S"))
    return path


class DemoFile:
    """Read access to a robomimic/MimicGen HDF5 file (ours or official). Use as a context manager.

    Attributes:
        path: the file. env_args: parsed ``data.attrs['env_args']``. names: demo names sorted by number.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(
                f"{self.path}: no such demonstration file; record demos with "
                "`dlp3d-eval data demos --task TASK` "
                "or put an official MimicGen HDF5 there"
            )
        try:
            self._h = h5py.File(self.path, "r")
        except OSError as e:
            raise CorruptFileError(
                self.path,
                f"not a readable HDF5 file, truncated or corrupt ({e})",
                "re-download it or re-record it with `dlp3d-eval data demos`",
            ) from e
        try:
            if "data" not in self._h:
                raise CorruptFileError(
                    self.path, "no 'data' group: not a robomimic/MimicGen demonstration file"
                )
            data = self._h["data"]
            if "env_args" not in data.attrs:
                raise CorruptFileError(self.path, "data group has no 'env_args' attribute (robomimic layout)")
            try:
                self.env_args = json.loads(_attr_str(data.attrs["env_args"]))
            except json.JSONDecodeError as e:
                raise CorruptFileError(self.path, f"data.attrs['env_args'] is not valid JSON ({e})") from e
            self.names = sorted((k for k in data.keys() if k.startswith("demo")), key=demo_sort_key)
            if not self.names:
                raise CorruptFileError(self.path, "the data group holds no demo_N groups")
            self.attrs = {k: data.attrs[k] for k in data.attrs.keys()}
        except BaseException:
            self._h.close()
            raise

    @property
    def summary(self) -> dict[str, Any] | None:
        """The scripted collector's ``data.attrs['dlp3d_summary']`` (task, demos, seed, noise, ...) parsed, or
        None for a file it did not write (an official MimicGen file)."""
        raw = self.attrs.get("dlp3d_summary")
        return None if raw is None else json.loads(_attr_str(raw))

    def __enter__(self) -> DemoFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._h.close()

    def __len__(self) -> int:
        return len(self.names)

    def mask(self, split: str) -> list[str]:
        """Demo names of split ``split`` from ``mask/<split>`` (KeyError listing the splits if absent)."""
        if "mask" not in self._h or split not in self._h["mask"]:
            have = list(self._h["mask"].keys()) if "mask" in self._h else []
            raise KeyError(f"{self.path}: no mask/{split} (splits present: {have or 'none'})")
        return sorted((_attr_str(n) for n in self._h["mask"][split][()]), key=demo_sort_key)

    def num_samples(self, name: str) -> int:
        return int(self._group(name).attrs.get("num_samples", self._group(name)["actions"].shape[0]))

    def _group(self, name: str):
        if name not in self.names:
            raise KeyError(
                f"{self.path}: no demo {name!r} (has {len(self.names)} demos: {self.names[:3]}...)"
            )
        return self._h["data"][name]

    def _read(self, g, key: str, name: str) -> np.ndarray:
        if key not in g:
            raise CorruptFileError(self.path, f"demo {name} has no '{key}' dataset (robomimic layout)")
        try:
            return np.asarray(g[key][()])
        except (OSError, RuntimeError) as e:
            raise CorruptFileError(
                self.path, f"demo {name}/{key} cannot be read, truncated or corrupt ({e})"
            ) from e

    def load(self, name: str, obs_keys: list[str] | None = None) -> Demo:
        """Reads one demo (all low-dimensional ``obs`` keys unless ``obs_keys`` is given)."""
        g = self._group(name)
        actions = self._read(g, "actions", name)
        states = self._read(g, "states", name)
        T = actions.shape[0]
        rewards = self._read(g, "rewards", name) if "rewards" in g else np.zeros(T)
        dones = self._read(g, "dones", name) if "dones" in g else np.r_[np.zeros(T - 1), 1].astype(np.int64)
        obs = {}
        if "obs" in g:
            keys = obs_keys if obs_keys is not None else list(g["obs"].keys())
            for k in keys:
                obs[k] = self._read(g["obs"], k, f"{name}/obs")
        for key, arr in [("states", states), ("rewards", rewards), ("dones", dones)] + [
            (f"obs/{k}", v) for k, v in obs.items()
        ]:
            if arr.shape[0] != T:
                raise CorruptFileError(
                    self.path, f"demo {name}: '{key}' has {arr.shape[0]} steps but 'actions' has {T}"
                )
        if not np.all(np.isfinite(actions)) or not np.all(np.isfinite(states)):
            raise CorruptFileError(self.path, f"demo {name}: actions/states contain NaN or inf")
        attrs = {k: g.attrs[k] for k in g.attrs.keys() if k not in ("model_file", "num_samples")}
        return Demo(
            name=name,
            actions=actions,
            states=states,
            rewards=rewards,
            dones=dones,
            obs=obs,
            model_file=_attr_str(g.attrs.get("model_file", "")),
            attrs=attrs,
        )

    def __iter__(self):
        for n in self.names:
            yield self.load(n)


def open_demos(path: str | os.PathLike) -> DemoFile:
    """Opens a demonstration HDF5 file (see :class:`DemoFile`)."""
    return DemoFile(path)
