"""``rlbench``: RLBench demonstration folders, read without RLBench (or PyRep / CoppeliaSim) installed.

On-disk layout (RLBench's ``dataset_generator.py``, ``rlbench/backend/const.py``)::

    <src>/<task>/variation<N>/variation_descriptions.pkl      list of instruction strings
    <src>/<task>/variation<N>/episodes/episode<M>/
        low_dim_obs.pkl                                        a pickled ``rlbench.demo.Demo`` (Observations)
        {front,overhead,left_shoulder,right_shoulder,wrist}_{rgb,depth,mask}/<i>.png

``low_dim_obs.pkl`` is unpickled by :class:`_DemoUnpickler`, which maps every ``rlbench.*`` / ``pyrep.*``
class to a light stand-in holding the pickled attributes, allows numpy's array reconstruction and a few
builtins, and refuses anything else (:class:`~dlp3d.core.io.CorruptFileError`): no RLBench import, and no
arbitrary code from the file. Each Observation's ``misc`` holds ``<cam>_camera_intrinsics`` (PyRep's
``K``: negative focal lengths, principal point ``res / 2``, integer pixel coordinates),
``<cam>_camera_extrinsics`` (the sensor's 4 x 4 pose in the world, camera-to-world, CoppeliaSim axes) and
``<cam>_camera_near`` / ``_far``.

Depth PNGs are RGB-encoded (``float_array_to_rgb_image``): ``v = (R * 65536 + G * 256 + B) / (2**24 - 1)``
is the depth normalised between the near and far planes: metric z-depth is ``near + v * (far - near)``
(:func:`decode_depth`). PyRep's camera frame has x and y mirrored against OpenCV's; :func:`opencv_camera`
turns ``(K, T)`` into the OpenCV ``K`` (positive focal lengths) and ``T_wc`` our geometry uses, giving the
same world points as PyRep's ``pointcloud_from_depth_and_camera_params``.

Each step's four views (front, overhead, left_shoulder, right_shoulder) are back-projected, fused, cropped to
the fixed workspace box (the authors' cache: ``pmin (-0.6, -0.65, 0.7)``, ``pmax (1.2, 0.65, 1.85)`` m) and
voxelised (mean RGB, occupancy; labels 0 on every occupied voxel: the demos' masks are not used). Per step the
dataset stores proprio ``[x, y, z, rot6d (6), gripper_open]`` (the gripper pose's quaternion as the first two
rotation-matrix columns, the policy package's layout) and the action ``proprio[t + 1]`` (absolute next pose;
the last step repeats its pose), in ``trajectories/<episode>.npz``. Splits are by episode (80/10/10).
"""

from __future__ import annotations

import io
import os
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from ...geometry import crop_to_box, fuse_views, voxelize
from ...io import CorruptFileError, sha256_file
from ..format import (
    MANIFEST_NAME,
    SPLITS,
    grid_dir_name,
    grid_key,
    read_manifest,
    read_npz,
    sample_id,
    split_ids,
    write_manifest,
    write_npz,
    write_voxel_sample,
)
from ..registry import DatasetUnavailableError
from ..synthetic.common import existing_manifest, progress_bar

__all__ = [
    "CAMERAS",
    "DEPTH_SCALE",
    "WORKSPACE_PMIN",
    "WORKSPACE_PMAX",
    "RLBenchConfig",
    "Episode",
    "find_episodes",
    "load_demo",
    "load_descriptions",
    "decode_depth",
    "encode_depth",
    "opencv_camera",
    "read_step",
    "quat_xyzw_to_rot6d",
    "episode_proprio",
    "convert_rlbench",
    "RLBenchTrajectories",
    "verify_trajectories",
]

CAMERAS = ("front", "overhead", "left_shoulder", "right_shoulder")
DEPTH_SCALE = 2**24 - 1
WORKSPACE_PMIN = (-0.6, -0.65, 0.7)
WORKSPACE_PMAX = (1.2, 0.65, 1.85)
_RECOLLECT = "re-copy the episode folder from the RLBench dataset (or regenerate it with RLBench)"


def _corrupt(path, problem: str) -> CorruptFileError:
    return CorruptFileError(path, problem, _RECOLLECT)


# ----------------------------------------------------------------------------------------------- pickles
class RLBenchObject:
    """Stand-in for a pickled RLBench/PyRep object: the pickled attributes, nothing else.
    ``rlbench_class`` is the original ``module.Class``."""

    rlbench_class = ""

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            for part in state:
                if isinstance(part, dict):
                    self.__dict__.update(part)
        elif isinstance(state, dict):
            self.__dict__.update(state)
        else:
            raise pickle.UnpicklingError(f"unexpected state of {self.rlbench_class}: {type(state).__name__}")

    def __len__(self) -> int:  # Demo
        return len(self.__dict__.get("_observations", []))

    def __getitem__(self, i: int) -> Any:
        return self.__dict__["_observations"][i]

    def __repr__(self) -> str:
        return f"<stand-in {self.rlbench_class} {sorted(self.__dict__)}>"


_STANDINS: dict[str, type] = {}
_NUMPY = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
}
_BUILTINS = {"set", "frozenset", "slice", "range", "complex", "bytearray", "object", "list", "dict", "tuple"}


class _DemoUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module.split(".")[0] in ("rlbench", "pyrep"):
            key = f"{module}.{name}"
            if key not in _STANDINS:
                _STANDINS[key] = type(name, (RLBenchObject,), {"rlbench_class": key, "__module__": __name__})
            return _STANDINS[key]
        if (module, name) in _NUMPY:
            mod = module.replace("numpy._core", "numpy.core")
            import importlib

            return getattr(importlib.import_module(mod), name)
        if module == "builtins" and name in _BUILTINS:
            import builtins

            return getattr(builtins, name)
        if (module, name) in (("copyreg", "_reconstructor"), ("collections", "OrderedDict")):
            import collections
            import copyreg

            return copyreg._reconstructor if module == "copyreg" else collections.OrderedDict
        raise pickle.UnpicklingError(f"refusing to load global {module}.{name}")


def _unpickle(path: Path) -> Any:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise
    try:
        return _DemoUnpickler(io.BytesIO(data)).load()
    except Exception as e:  # UnpicklingError, EOFError, ValueError, AttributeError, ... on a bad file
        raise _corrupt(path, f"not a readable RLBench pickle ({type(e).__name__}: {e})") from e


def load_demo(path: str | os.PathLike) -> list[Any]:
    """The Observations (stand-ins) of a ``low_dim_obs.pkl``, in step order."""
    path = Path(path)
    obj = _unpickle(path)
    obs = obj.__dict__.get("_observations") if isinstance(obj, RLBenchObject) else obj
    if not isinstance(obs, list) or not obs:
        raise _corrupt(
            path, f"expected a Demo with a non-empty list of Observations, got {type(obj).__name__}"
        )
    for i, o in enumerate(obs):
        if not isinstance(getattr(o, "misc", None), dict):
            raise _corrupt(
                path, f"observation {i} has no 'misc' dict (camera intrinsics/extrinsics/near/far)"
            )
    return obs


def load_descriptions(path: str | os.PathLike) -> list[str]:
    """A ``variation_descriptions.pkl``: list of instruction strings."""
    path = Path(path)
    d = _unpickle(path)
    if not isinstance(d, list) or not all(isinstance(s, str) for s in d):
        raise _corrupt(path, f"expected a list of strings, got {type(d).__name__}")
    return d


# ----------------------------------------------------------------------------------------------- images
def _read_png(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.exists():
        raise _corrupt(path, "image missing (the episode folder is incomplete)")
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode not in ("RGB", "RGBA"):
                raise _corrupt(path, f"expected an RGB PNG, got mode {im.mode}")
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise _corrupt(path, f"unreadable or truncated PNG ({type(e).__name__}: {e})") from e


def decode_depth(rgb: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric z-depth ``[H, W]`` float64 of an RGB-encoded depth image ``[H, W, 3]`` uint8 (R most
    significant): ``near + (R * 65536 + G * 256 + B) / (2**24 - 1) * (far - near)``."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"decode_depth: expected uint8 [H, W, 3], got {rgb.dtype} {list(rgb.shape)}")
    if not (np.isfinite(near) and np.isfinite(far) and 0 <= near < far):
        raise ValueError(f"decode_depth: need finite 0 <= near < far, got {near}, {far}")
    code = (rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8) | rgb[..., 2]
    return near + code / DEPTH_SCALE * (far - near)


def encode_depth(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """Inverse of :func:`decode_depth` (RLBench's ``float_array_to_rgb_image`` of the normalised depth)."""
    v = np.clip((np.asarray(depth, dtype=np.float64) - near) / (far - near), 0, 1)
    code = np.floor(v * DEPTH_SCALE + 0.5).astype(np.int64)
    return np.stack([(code >> 16) & 255, (code >> 8) & 255, code & 255], -1).astype(np.uint8)


def opencv_camera(K: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PyRep ``(intrinsics, extrinsics)`` -> OpenCV ``(K, T_wc)``: focal lengths made positive and the camera
    axes they mirrored flipped in ``T_wc``, so ``backproject`` gives PyRep's world points."""
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise ValueError(f"camera: expected K [3, 3] and extrinsics [4, 4], got {K.shape}, {T.shape}")
    s = np.sign(np.array([K[0, 0], K[1, 1]]))
    if np.any(s == 0):
        raise ValueError(f"camera: zero focal length in K {K.tolist()}")
    K2 = K.copy()
    K2[0, 0], K2[1, 1] = abs(K[0, 0]), abs(K[1, 1])
    F = np.diag([s[0], s[1], 1.0, 1.0])
    return K2, T @ F


# ----------------------------------------------------------------------------------------------- episodes
@dataclass(frozen=True)
class Episode:
    task: str
    variation: int
    episode: int
    path: Path

    @property
    def key(self) -> str:
        return f"{self.task}_v{self.variation:03d}_e{self.episode:04d}"


def _num(p: Path, prefix: str) -> int | None:
    m = re.fullmatch(rf"{prefix}(\d+)", p.name)
    return int(m.group(1)) if m else None


def find_episodes(src: str | os.PathLike, task: str) -> list[Episode]:
    """Episodes of ``<src>/<task>/variation*/episodes/episode*/`` in (variation, episode) order."""
    root = Path(src) / task
    if not root.is_dir():
        raise DatasetUnavailableError(
            f"RLBench task folder not found: {root}. Put RLBench demos (dataset_generator.py output, "
            "e.g. PerAct's data) at <root>/external/rlbench/<task>/variation<N>/episodes/episode<M>/"
        )
    eps = []
    for vdir in root.iterdir():
        v = _num(vdir, "variation")
        if v is None or not (vdir / "episodes").is_dir():
            continue
        for edir in (vdir / "episodes").iterdir():
            e = _num(edir, "episode")
            if e is not None and (edir / "low_dim_obs.pkl").exists():
                eps.append(Episode(task, v, e, edir))
    if not eps:
        raise DatasetUnavailableError(f"{root}: no variation<N>/episodes/episode<M>/low_dim_obs.pkl found")
    return sorted(eps, key=lambda e: (e.variation, e.episode))


def read_step(ep: Episode, obs: Any, i: int, cameras: tuple[str, ...] = CAMERAS) -> dict[str, np.ndarray]:
    """Step ``i``'s views: ``rgb [V, H, W, 3]`` uint8, ``depth [V, H, W]`` metric, OpenCV ``K [V, 3, 3]``,
    ``T_wc [V, 4, 4]``."""
    rgbs, depths, Ks, Ts = [], [], [], []
    for cam in cameras:
        misc = obs.misc
        keys = [f"{cam}_camera_{k}" for k in ("intrinsics", "extrinsics", "near", "far")]
        missing = [k for k in keys if k not in misc]
        if missing:
            raise _corrupt(ep.path / "low_dim_obs.pkl", f"step {i}: misc lacks {missing}")
        rgb = _read_png(ep.path / f"{cam}_rgb" / f"{i}.png")
        enc = _read_png(ep.path / f"{cam}_depth" / f"{i}.png")
        if enc.shape != rgb.shape:
            raise _corrupt(
                ep.path / f"{cam}_depth" / f"{i}.png", f"size {enc.shape[:2]} != rgb {rgb.shape[:2]}"
            )
        near, far = float(misc[keys[2]]), float(misc[keys[3]])
        try:
            depths.append(decode_depth(enc, near, far))
            K, T = opencv_camera(misc[keys[0]], misc[keys[1]])
        except ValueError as e:
            raise _corrupt(ep.path / "low_dim_obs.pkl", f"step {i}, camera {cam}: {e}") from e
        rgbs.append(rgb)
        Ks.append(K)
        Ts.append(T)
    return {"rgb": np.stack(rgbs), "depth": np.stack(depths), "K": np.stack(Ks), "T_wc": np.stack(Ts)}


def quat_xyzw_to_rot6d(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` (x, y, z, w) -> first two rotation-matrix columns ``[..., 6]``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    c1 = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], -1)
    c2 = np.stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)], -1)
    return np.concatenate([c1, c2], -1)


def episode_proprio(ep: Episode, obs: list[Any]) -> dict[str, np.ndarray]:
    """``gripper_pose [T, 7]``, ``gripper_open [T]``, ``proprio [T, 10]`` and ``actions [T, 10]`` (next
    step's proprio; the last repeats)."""
    try:
        pose = np.stack([np.asarray(o.gripper_pose, dtype=np.float64).reshape(7) for o in obs])
        grip = np.array([float(o.gripper_open) for o in obs])
    except (AttributeError, TypeError, ValueError) as e:
        raise _corrupt(
            ep.path / "low_dim_obs.pkl", f"observations lack gripper_pose [7] / gripper_open ({e})"
        ) from e
    if not np.all(np.isfinite(pose)) or not np.all(np.isfinite(grip)):
        raise _corrupt(ep.path / "low_dim_obs.pkl", "gripper pose/open contain NaN/inf")
    prop = np.concatenate([pose[:, :3], quat_xyzw_to_rot6d(pose[:, 3:]), grip[:, None]], 1)
    actions = np.concatenate([prop[1:], prop[-1:]], 0)
    return {"gripper_pose": pose, "gripper_open": grip, "proprio": prop, "actions": actions}


# ----------------------------------------------------------------------------------------------- dataset
@dataclass
class RLBenchConfig(Config):
    """What ``dlp3d-eval data rlbench`` converts."""

    task: str = doc("close_jar", "RLBench task folder name under the source directory")
    resolutions: list[int] = doc(lambda: [64], "voxel grid resolutions N (N^3) to write", factory=True)
    cameras: list[str] = doc(lambda: list(CAMERAS), "cameras fused per step", factory=True)
    pmin: list[float] = doc(lambda: list(WORKSPACE_PMIN), "workspace box minimum (x, y, z), m", factory=True)
    pmax: list[float] = doc(lambda: list(WORKSPACE_PMAX), "workspace box maximum (x, y, z), m", factory=True)
    max_episodes: int = doc(0, "convert at most this many episodes (0: all)")
    stride: int = doc(1, "keep every stride-th step of each episode")

    def validate(self) -> None:
        if not self.resolutions or min(self.resolutions) < 1:
            raise ValueError(f"resolutions: need positive grid sizes, got {self.resolutions}")
        bad = [c for c in self.cameras if c not in CAMERAS + ("wrist",)]
        if bad or not self.cameras:
            raise ValueError(f"cameras: unknown {bad}; choose from {list(CAMERAS) + ['wrist']}")
        if self.stride < 1 or self.max_episodes < 0:
            raise ValueError(
                f"stride >= 1 and max_episodes >= 0 required, got {self.stride}, {self.max_episodes}"
            )


def _grid_entry(res: int, cfg: RLBenchConfig, files: dict[str, str]) -> dict[str, Any]:
    size = (np.asarray(cfg.pmax) - np.asarray(cfg.pmin)) / res
    return {
        "dir": grid_dir_name(res),
        "shape": [res] * 3,
        "voxel_size": size.tolist(),
        "has_rgb": True,
        "files": files,
    }


def convert_rlbench(
    dataset_dir: str | os.PathLike,
    src: str | os.PathLike,
    cfg: RLBenchConfig | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Converts the RLBench demos of ``cfg.task`` under ``src`` into a voxel dataset in ``dataset_dir``
    (one sample per kept step; ``trajectories/<episode>.npz`` with proprio and actions)."""
    cfg = cfg or RLBenchConfig()
    cfg.validate()
    eps = find_episodes(src, cfg.task)
    if cfg.max_episodes:
        eps = eps[: cfg.max_episodes]
    out = Path(dataset_dir)
    gen = {
        "name": "rlbench",
        **{k: v for k, v in cfg.to_dict().items() if k != "resolutions"},
        "src": str(Path(src).resolve()),
        "episodes": [e.key for e in eps],
    }
    m = existing_manifest(out, gen, overwrite)
    res_list = sorted({int(r) for r in cfg.resolutions})
    if m is not None and all(grid_key(r) in m["grids"] for r in res_list):
        return out
    if m is not None:  # same episodes, more resolutions: re-fuse from the source images
        res_list = sorted(set(res_list) | {int(k.split("x")[0]) for k in m["grids"]})
    if (out / MANIFEST_NAME).exists():
        (out / MANIFEST_NAME).unlink()
    descs: dict[int, list[str]] = {}
    episodes, traj_files = [], {}
    grid_files: dict[int, dict[str, str]] = {r: {} for r in res_list}
    loaded = [(e, load_demo(e.path / "low_dim_obs.pkl")) for e in eps]
    total = sum(len(range(0, len(o), cfg.stride)) for _, o in loaded)
    n = 0
    cams = tuple(cfg.cameras)
    with progress_bar(total, f"rlbench {cfg.task}", progress) as bar:
        for ep, obs in loaded:
            if ep.variation not in descs:
                p = ep.path.parent.parent / "variation_descriptions.pkl"
                descs[ep.variation] = load_descriptions(p) if p.exists() else []
            steps = list(range(0, len(obs), cfg.stride))
            first = n
            for i in steps:
                v = read_step(ep, obs[i], i, cams)
                cloud, n_invalid = fuse_views(list(v["depth"]), list(v["K"]), list(v["T_wc"]), list(v["rgb"]))
                cloud.labels = np.zeros(len(cloud), dtype=np.int64)
                kept = crop_to_box(cloud, cfg.pmin, cfg.pmax).cloud
                if len(kept) == 0:
                    raise _corrupt(
                        ep.path,
                        f"step {i}: no point of the fused views lies in the workspace box "
                        f"{cfg.pmin}..{cfg.pmax} (wrong camera matrices or bounds?)",
                    )
                meta = {
                    "scene_id": sample_id(n),
                    "episode": ep.key,
                    "step": i,
                    "n_objects": 0,
                    "n_invalid_pixels": int(n_invalid),
                    "cameras": list(cams),
                }
                for r in res_list:
                    g = voxelize(cloud, pmin=cfg.pmin, pmax=cfg.pmax, resolution=r, mode="rgb")
                    sid = sample_id(n)
                    grid_files[r][f"{sid}.npz"] = write_voxel_sample(
                        out / grid_dir_name(r) / f"{sid}.npz",
                        g,
                        source=f"{ep.path.relative_to(Path(src))}/step {i}",
                        meta=meta,
                    )
                n += 1
                bar.update(1)
            tr = episode_proprio(ep, obs)
            sel = np.asarray(steps)
            arrays = {k: v[sel] for k, v in tr.items()}
            arrays["steps"] = sel.astype(np.int64)
            traj_files[f"{ep.key}.npz"] = write_npz(
                out / "trajectories" / f"{ep.key}.npz",
                arrays,
                {"episode": ep.key, "descriptions": descs[ep.variation]},
            )
            episodes.append(
                {
                    "key": ep.key,
                    "variation": ep.variation,
                    "episode": ep.episode,
                    "first": first,
                    "n_frames": len(steps),
                    "descriptions": descs[ep.variation],
                }
            )
    ep_split = split_ids(len(episodes))
    splits = {
        s: [
            sample_id(k)
            for e in ep_split[s]
            for k in range(
                episodes[int(e)]["first"], episodes[int(e)]["first"] + episodes[int(e)]["n_frames"]
            )
        ]
        for s in SPLITS
    }
    manifest = {
        "kind": "voxels",
        "name": "rlbench",
        "generator": gen,
        "count": n,
        "counts": {k: len(v) for k, v in splits.items()},
        "splits": splits,
        "episode_splits": {s: [episodes[int(e)]["key"] for e in ep_split[s]] for s in SPLITS},
        "workspace": {"pmin": list(cfg.pmin), "pmax": list(cfg.pmax)},
        "labels": "-1 empty, 0 every occupied voxel (RLBench masks are not used)",
        "n_objects": [0] * n,
        "source": "RLBench demonstrations",
        "task": cfg.task,
        "episodes": episodes,
        "proprio": "[x, y, z, rot6d (6), gripper_open]; actions = next step's proprio",
        "trajectories": {"dir": "trajectories", "files": traj_files},
        "grids": {grid_key(r): _grid_entry(r, cfg, grid_files[r]) for r in res_list},
    }
    write_manifest(out, manifest)
    return out


class RLBenchTrajectories:
    """Per-episode access for policy datasets: ``len()`` episodes of a split; ``[i]`` -> ``episode``,
    ``proprio [T, 10]``, ``actions [T, 10]`` float32 tensors, ``gripper_pose [T, 7]``, ``gripper_open [T]``,
    ``descriptions`` and ``frames`` (the sample indices of the episode's voxel frames, in order)."""

    def __init__(self, dataset_dir: str | os.PathLike, split: str = "train"):
        self.root = Path(dataset_dir)
        self.manifest = read_manifest(self.root)
        if self.manifest.get("name") != "rlbench":
            raise ValueError(f"{self.root}: not an RLBench dataset (name={self.manifest.get('name')!r})")
        keys = (
            [e["key"] for e in self.manifest["episodes"]]
            if split == "all"
            else self.manifest["episode_splits"][split]
        )
        self.episodes = [e for e in self.manifest["episodes"] if e["key"] in set(keys)]

    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        e = self.episodes[i]
        t = self.manifest["trajectories"]
        name = f"{e['key']}.npz"
        arrays, meta = read_npz(
            self.root / t["dir"] / name,
            expected_sha256=t["files"][name],
            required=("proprio", "actions", "gripper_pose", "gripper_open", "steps"),
        )
        out = {
            k: torch.from_numpy(np.ascontiguousarray(arrays[k], dtype=np.float32))
            for k in ("proprio", "actions", "gripper_pose", "gripper_open")
        }
        out.update(
            episode=e["key"],
            descriptions=meta.get("descriptions", []),
            frames=list(range(e["first"], e["first"] + e["n_frames"])),
            steps=arrays["steps"].tolist(),
        )
        return out

    def voxels(self, i: int, t: int, resolution: int = 64) -> dict[str, Any]:
        """Frame ``t`` of episode ``i``: ``rgbo [4, D, H, W]``, ``occ [1, D, H, W]``, ``labels [D, H, W]``."""
        import torch

        from ..format import dense_from_sparse, read_voxel_sample

        e = self.episodes[i]
        if not 0 <= t < e["n_frames"]:
            raise IndexError(f"frame {t} out of range for episode {e['key']} ({e['n_frames']} frames)")
        key = grid_key(resolution)
        if key not in self.manifest["grids"]:
            raise KeyError(f"{self.root}: no grids at {key}; convert with --resolution {resolution}")
        g = self.manifest["grids"][key]
        name = f"{sample_id(e['first'] + t)}.npz"
        rgb, occ, labels = dense_from_sparse(
            read_voxel_sample(self.root / g["dir"] / name, expected_sha256=g["files"][name])
        )
        occ_t = torch.from_numpy(occ)
        return {
            "rgbo": torch.cat([torch.from_numpy(rgb), occ_t], 0),
            "occ": occ_t,
            "labels": torch.from_numpy(labels),
        }


def verify_trajectories(dataset_dir: str | os.PathLike) -> int:
    """Checks every trajectory file's SHA-256; returns how many were checked."""
    root = Path(dataset_dir)
    t = read_manifest(root)["trajectories"]
    for name, sha in t["files"].items():
        if sha256_file(root / t["dir"] / name) != sha:
            raise _corrupt(root / t["dir"] / name, "SHA-256 does not match the dataset manifest")
    return len(t["files"])
