"""Dependency-free mesh readers (Wavefront OBJ + MTL, binary/ASCII STL), area-uniform colour sampling.

:func:`read_obj` reads vertices, texture coordinates, faces (polygons are fan-triangulated; ``v``, ``v/vt``,
``v//vn`` and ``v/vt/vn`` corners; negative indices count from the end of the vertex list) and the materials
of the ``mtllib`` files (``Kd`` diffuse colour, ``map_Kd`` diffuse texture, relative to the MTL file).
:func:`read_stl` reads binary or ASCII STL. :func:`sample_surface` draws area-uniform surface points with
their colours: ``Kd`` (times the ``map_Kd`` texture at the point's interpolated texture coordinate, when the
texture is readable), the texture alone without ``Kd``, and :data:`DEFAULT_GREY` for faces without a material.
Malformed files raise :class:`dlp3d.core.io.CorruptFileError` naming the file and the problem.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...io import CorruptFileError

__all__ = [
    "Material",
    "Mesh",
    "read_obj",
    "read_mtl",
    "read_stl",
    "read_mesh",
    "sample_surface",
    "DEFAULT_GREY",
]

DEFAULT_GREY = (0.5, 0.5, 0.5)
_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@dataclass
class Material:
    """An MTL material: ``kd`` diffuse RGB in [0, 1] (None if absent), ``texture`` ``[H, W, 3]`` float32 in
    [0, 1] (None if absent or unreadable), ``texture_path`` as resolved."""

    name: str
    kd: np.ndarray | None = None
    texture: np.ndarray | None = None
    texture_path: str | None = None


@dataclass
class Mesh:
    """A triangle mesh.

    Attributes:
        vertices: ``[V, 3]`` float64. faces: ``[F, 3]`` int64 vertex indices.
        material: ``[F]`` int64 index into ``materials`` (-1: no material).
        uv: ``[F, 3, 2]`` float64 per-corner texture coordinates (NaN where the file gives none), or None.
        materials: the materials faces refer to. source: the file it came from.
    """

    vertices: np.ndarray
    faces: np.ndarray
    material: np.ndarray
    uv: np.ndarray | None = None
    materials: list[Material] = field(default_factory=list)
    source: str = ""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(min [3], max [3])`` of the vertices the faces use."""
        used = self.vertices[np.unique(self.faces)]
        return used.min(0), used.max(0)


def _corrupt(path, problem: str) -> CorruptFileError:
    return CorruptFileError(path, problem, "re-download or re-export the mesh file")


def _load_texture(path: Path) -> np.ndarray | None:
    try:
        from PIL import Image

        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.float32) / np.float32(255.0)
    except (OSError, ValueError):
        return None  # a missing/unreadable texture leaves the Kd colour


def read_mtl(path: str | os.PathLike, *, load_textures: bool = True) -> dict[str, Material]:
    """Materials of an MTL file by name (``Kd``, ``map_Kd``; other statements are ignored)."""
    path = Path(path)
    out: dict[str, Material] = {}
    cur: Material | None = None
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise _corrupt(path, f"cannot read the MTL file ({e})") from e
    for raw in text.splitlines():  # MTL files are a few lines per material
        tok = raw.strip().split()
        if not tok or tok[0].startswith("#"):
            continue
        key = tok[0]
        if key == "newmtl":
            cur = Material(" ".join(tok[1:]))
            out[cur.name] = cur
        elif cur is None:
            continue
        elif key == "Kd" and len(tok) >= 4:
            try:
                kd = np.array([float(t) for t in tok[1:4]])
            except ValueError as e:
                raise _corrupt(path, f"material {cur.name!r}: bad Kd {tok[1:4]}") from e
            if not np.all(np.isfinite(kd)):
                raise _corrupt(path, f"material {cur.name!r}: non-finite Kd {tok[1:4]}")
            cur.kd = np.clip(kd, 0.0, 1.0)
        elif key == "map_Kd" and len(tok) >= 2:
            tex = (path.parent / tok[-1].replace("\\", "/")).resolve()
            cur.texture_path = str(tex)
            if load_textures:
                cur.texture = _load_texture(tex)
    return out


def _parse_corners(face_lines: list[str], path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fan-triangulates ``f`` statements: ``(vertex idx [T, 3], texcoord idx [T, 3] (0 none), row [T])``
    with the file's 1-based (or negative) indices."""
    toks = [ln.split() for ln in face_lines]
    counts = np.array([len(t) for t in toks], dtype=np.int64)
    if counts.size and counts.min() < 3:
        raise _corrupt(path, f"a face has {int(counts.min())} vertices (need at least 3)")
    flat = [c.split("/") for t in toks for c in t]
    try:
        vi = np.array([int(c[0]) for c in flat], dtype=np.int64)
        ti = np.array([int(c[1]) if len(c) > 1 and c[1] else 0 for c in flat], dtype=np.int64)
    except ValueError as e:
        raise _corrupt(path, f"malformed face statement ({e})") from e
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # fan: (c0, c_j, c_j+1) for j = 1..n-2, vectorised over all polygons
    n_tri = counts - 2
    row = np.repeat(np.arange(len(counts)), n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    base = starts[row]
    idx = np.stack([base, base + j, base + j + 1], 1)
    return vi[idx], ti[idx], row


def _resolve(idx: np.ndarray, n: int, what: str, path: Path) -> np.ndarray:
    out = np.where(idx < 0, n + idx, idx - 1)
    if out.size and (out.min() < 0 or out.max() >= n):
        raise _corrupt(
            path,
            f"a face refers to {what} {int(idx.flat[np.argmax((out < 0) | (out >= n))])} "
            f"but the file has {n}",
        )
    return out


def read_obj(path: str | os.PathLike, *, load_textures: bool = True) -> Mesh:
    """Reads a Wavefront OBJ (and the materials of its ``mtllib`` files) as a triangle :class:`Mesh`."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"OBJ file not found: {path}")
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise _corrupt(path, f"cannot read the OBJ file ({e})") from e
    vs = re.findall(rf"^v[ \t]+({_FLOAT})[ \t]+({_FLOAT})[ \t]+({_FLOAT})", text, re.M)
    vts = re.findall(rf"^vt[ \t]+({_FLOAT})(?:[ \t]+({_FLOAT}))?", text, re.M)
    n_v_lines = len(re.findall(r"^v[ \t]", text, re.M))
    if len(vs) != n_v_lines:
        raise _corrupt(path, f"{n_v_lines - len(vs)} malformed vertex ('v') lines")
    V = np.array(vs, dtype=np.float64).reshape(-1, 3)
    VT = np.array([(a, b or 0.0) for a, b in vts], dtype=np.float64).reshape(-1, 2)
    if V.size and not np.all(np.isfinite(V)):
        raise _corrupt(path, "vertex coordinates contain NaN/inf")
    materials: dict[str, Material] = {}
    for lib in re.findall(r"^mtllib[ \t]+(.+?)\s*$", text, re.M):
        p = path.parent / lib.strip()
        if p.exists():
            materials.update(read_mtl(p, load_textures=load_textures))
    names = list(materials)
    # faces, grouped by the material in force ("usemtl" splits the file into runs)
    parts = re.split(r"^usemtl[ \t]+(.*?)\s*$", text, flags=re.M)
    runs = [(None, parts[0])] + [(parts[i], parts[i + 1]) for i in range(1, len(parts) - 1, 2)]
    fv, ft, fm = [], [], []
    for mat, chunk in runs:
        lines = re.findall(r"^f[ \t]+(.*?)\s*$", chunk, re.M)
        if not lines:
            continue
        vi, ti, _ = _parse_corners(lines, path)
        fv.append(vi)
        ft.append(ti)
        m = names.index(mat.strip()) if mat is not None and mat.strip() in materials else -1
        fm.append(np.full(len(vi), m, dtype=np.int64))
    if not fv:
        raise _corrupt(path, "the OBJ file has no faces")
    faces = _resolve(np.concatenate(fv), len(V), "vertex", path)
    tidx = np.concatenate(ft)
    uv = None
    if len(VT):
        has = tidx != 0
        t = np.where(has, _resolve(np.where(has, tidx, 1), len(VT), "texture coordinate", path), 0)
        uv = np.where(has[..., None], VT[t], np.nan)
    return Mesh(V, faces, np.concatenate(fm), uv, [materials[n] for n in names], str(path))


def read_stl(path: str | os.PathLike) -> Mesh:
    """Reads a binary or ASCII STL file (no materials: sampled points are :data:`DEFAULT_GREY`)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"STL file not found: {path}")
    data = path.read_bytes()
    tris = None
    if len(data) >= 84:
        n = int(np.frombuffer(data, "<u4", 1, 80)[0])
        if len(data) == 84 + 50 * n:
            rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tris = np.frombuffer(data, rec, n, 84)["v"].astype(np.float64)
    if tris is None:
        head = data[:5].lower()
        if head != b"solid":
            raise _corrupt(
                path, "neither a binary STL (size does not match the triangle count) nor ASCII STL"
            )
        text = data.decode("ascii", errors="replace")
        vals = re.findall(rf"vertex\s+({_FLOAT})\s+({_FLOAT})\s+({_FLOAT})", text)
        if len(vals) % 3 or len(vals) != text.count("vertex"):
            raise _corrupt(path, "malformed ASCII STL (vertex lines do not form whole triangles)")
        tris = np.array(vals, dtype=np.float64).reshape(-1, 3, 3)
    if tris.shape[0] == 0:
        raise _corrupt(path, "the STL file has no triangles")
    if not np.all(np.isfinite(tris)):
        raise _corrupt(path, "vertex coordinates contain NaN/inf")
    F = tris.shape[0]
    return Mesh(tris.reshape(-1, 3), np.arange(3 * F).reshape(F, 3), np.full(F, -1), None, [], str(path))


def read_mesh(path: str | os.PathLike, *, load_textures: bool = True) -> Mesh:
    """:func:`read_obj` or :func:`read_stl` by file extension."""
    ext = Path(path).suffix.lower()
    if ext == ".obj":
        return read_obj(path, load_textures=load_textures)
    if ext == ".stl":
        return read_stl(path)
    raise ValueError(f"read_mesh: unsupported mesh format {ext!r} ({path}); expected .obj or .stl")


def _texture_lookup(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-texel colours ``[N, 3]`` at ``uv [N, 2]`` (wrapping; v = 0 is the bottom row)."""
    H, W = tex.shape[:2]
    u = np.mod(uv[:, 0], 1.0)
    v = np.mod(uv[:, 1], 1.0)
    x = np.clip(np.rint(u * (W - 1)).astype(np.int64), 0, W - 1)
    y = np.clip(np.rint((1.0 - v) * (H - 1)).astype(np.int64), 0, H - 1)
    return tex[y, x]


def sample_surface(mesh: Mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform surface points ``[n, 3]`` and their colours ``[n, 3]`` float32 in [0, 1]."""
    A, B, C = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1)
    total = float(area.sum())
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"sample_surface({mesh.source}): the mesh has zero surface area")
    cdf = np.cumsum(area) / total
    f = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(area) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1.0 - s, s * (1.0 - r2), s * r2], 1)  # barycentric, area-uniform
    pts = w[:, :1] * A[f] + w[:, 1:2] * B[f] + w[:, 2:] * C[f]
    colors = np.broadcast_to(np.asarray(DEFAULT_GREY, dtype=np.float64), (n, 3)).copy()
    mat = mesh.material[f]
    for m, material in enumerate(mesh.materials):  # a handful of materials; each vectorised over its points
        sel = np.flatnonzero(mat == m)
        if sel.size == 0:
            continue
        c = np.ones((sel.size, 3)) if material.kd is None else np.broadcast_to(material.kd, (sel.size, 3))
        if material.texture is not None and mesh.uv is not None:
            uv = np.einsum("nk,nkj->nj", w[sel], mesh.uv[f[sel]])
            ok = np.all(np.isfinite(uv), 1)
            tex = np.ones((sel.size, 3))
            tex[ok] = _texture_lookup(material.texture, uv[ok])
            c = c * tex
        elif material.kd is None:
            c = np.broadcast_to(np.asarray(DEFAULT_GREY), (sel.size, 3))
        colors[sel] = c
    return pts, colors.astype(np.float32)
