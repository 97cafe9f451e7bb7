"""MuJoCo offscreen RGB-D rendering of tabletop scenes with per-pixel instance labels.

A scene becomes an MJCF model (a table box with its top at z = 0, one geom per object, fixed cameras looking
at the table), rendered with :class:`mujoco.Renderer` three times per camera:

* colour;
* depth: metric z-depth (MuJoCo's renderer linearises the depth buffer; rows are flipped so row 0 is the top);
* segmentation: geom ids mapped to instance labels (table 0, object k -> k, no surface -> -1; depth is marked
  invalid there too).

Cameras are stored in the dlp3d convention (docs/ARCHITECTURE.md): OpenCV ``K`` and camera-to-world ``T_wc``
with OpenCV axes. MuJoCo cameras look along their -z axis with y up, so ``R_wc = R_mujoco @ diag(1, -1, -1)``.

Headless rendering needs ``MUJOCO_GL=egl`` (or ``osmesa``); this module sets ``MUJOCO_GL=egl`` if unset.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...config import Config, doc
from ...geometry import intrinsics_from_fovy

__all__ = [
    "CameraConfig",
    "GeomSpec",
    "look_at",
    "camera_poses",
    "build_mjcf",
    "render_scene",
    "RenderedViews",
]


@dataclass
class CameraConfig(Config):
    """Fixed cameras on a circle around the table, all looking at ``target``."""

    n_views: int = doc(1, "number of cameras (view k at azimuth azimuth0 + 360 k / n_views degrees)")
    image_size: int = doc(64, "square image side in pixels (e.g. 64 or 128)")
    fovy: float = doc(45.0, "vertical field of view (degrees)")
    distance: float = doc(1.0, "camera distance to the target (m)")
    elevation: float = doc(50.0, "camera elevation above the table plane (degrees)")
    azimuth0: float = doc(-90.0, "azimuth of view 0 (degrees; -90 = in front of the table, on the -y side)")
    target: list[float] = doc(
        lambda: [0.0, 0.0, 0.03], "point the cameras look at (x, y, z), m", factory=True
    )
    near: float = doc(
        0.3, "depth normalisation near plane (m): x's depth channel is (d - near) / (far - near)"
    )
    far: float = doc(2.0, "depth normalisation far plane (m)")

    def validate(self) -> None:
        if self.n_views < 1:
            raise ValueError(f"n_views: need at least one camera, got {self.n_views}")
        if not 8 <= self.image_size <= 2048:
            raise ValueError(f"image_size: expected 8..2048 pixels, got {self.image_size}")
        if not 0 < self.near < self.far:
            raise ValueError(f"near/far: need 0 < near < far, got {self.near}, {self.far}")
        if not -89.9 <= self.elevation <= 89.9:
            raise ValueError(
                f"elevation: expected -89.9..89.9 degrees (a look-at with world up z), got {self.elevation}"
            )


@dataclass
class GeomSpec:
    """One MJCF geom. ``kind``: "box" | "ellipsoid" | "cylinder" | "mesh" (convex hull of ``vertices``).

    ``size`` follows MJCF (half sizes / radii), ``pos``/``quat`` (w, x, y, z) the geom frame in the world,
    ``rgba`` its colour, ``label`` its instance label (0 table, k >= 1 object k).
    """

    name: str
    kind: str
    label: int
    rgba: np.ndarray
    pos: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    size: np.ndarray | None = None
    vertices: np.ndarray | None = None  # [N, 3] in the geom frame (mesh only)


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def look_at(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera rotation ``[3, 3]`` (columns: camera x, y, z in world; looks along -z, y up)."""
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return np.stack([x, y, -fwd], 1)


def camera_poses(cfg: CameraConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(position [3], MuJoCo rotation [3, 3])`` of every camera."""
    t = np.asarray(cfg.target, dtype=np.float64)
    out = []
    el = np.deg2rad(cfg.elevation)
    for k in range(cfg.n_views):
        az = np.deg2rad(cfg.azimuth0 + 360.0 * k / cfg.n_views)
        pos = t + cfg.distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append((pos, look_at(pos, t)))
    return out


def _fmt(v: Any) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def build_mjcf(
    geoms: list[GeomSpec], cams: CameraConfig, *, table_size: tuple[float, float], table_rgba: np.ndarray
) -> str:
    """MJCF text of a static scene: the table (top at z = 0), the geoms, the cameras of ``cams``."""
    S = cams.image_size
    assets, bodies = [], []
    for g in geoms:
        common = f'name="{g.name}" rgba="{_fmt(g.rgba)}" pos="{_fmt(g.pos)}" quat="{_fmt(g.quat)}"'
        if g.kind == "mesh":
            if g.vertices is None:
                raise ValueError(f"geom {g.name}: a mesh geom needs vertices")
            assets.append(f'<mesh name="m_{g.name}" vertex="{_fmt(g.vertices)}"/>')
            bodies.append(f'<geom type="mesh" mesh="m_{g.name}" {common}/>')
        elif g.kind in ("box", "ellipsoid", "cylinder", "sphere"):
            bodies.append(f'<geom type="{g.kind}" size="{_fmt(g.size)}" {common}/>')
        else:
            raise ValueError(f"geom {g.name}: unknown kind {g.kind!r}")
    cam_xml = []
    for k, (pos, R) in enumerate(camera_poses(cams)):
        xy = np.concatenate([R[:, 0], R[:, 1]])
        cam_xml.append(
            f'<camera name="cam{k}" mode="fixed" pos="{_fmt(pos)}" xyaxes="{_fmt(xy)}" fovy="{cams.fovy}"/>'
        )
    tx, ty = table_size[0] / 2, table_size[1] / 2
    zfar = 3.0 * max(cams.far, cams.distance + 1.0)
    return f"""<mujoco model="dlp3d_scene">
  <compiler angle="radian"/>
  <statistic extent="1" center="0 0 0"/>
  <visual>
    <global offwidth="{S}" offheight="{S}"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.02" zfar="{zfar:.4g}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.55 0.55 0.55" specular="0 0 0"/>
  </visual>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>{"".join(assets)}</asset>
  <worldbody>
    <light directional="true" pos="0.3 -0.4 2" dir="-0.15 0.2 -1" diffuse="0.35 0.35 0.35" specular="0 0 0"
           castshadow="false"/>
    <geom name="table" type="box" size="{tx:.6g} {ty:.6g} 0.01" pos="0 0 -0.01" rgba="{_fmt(table_rgba)}"/>
    {"".join(bodies)}
    {"".join(cam_xml)}
  </worldbody>
</mujoco>"""


@dataclass
class RenderedViews:
    """Rendered views: ``rgb [V, H, W, 3]`` uint8, ``depth [V, H, W]`` float32 (0 invalid),
    ``labels [V, H, W]`` int64, ``K [V, 3, 3]``, ``T_wc [V, 4, 4]``."""

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    K: np.ndarray
    T_wc: np.ndarray


def _import_mujoco():
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except ImportError as e:  # pragma: no cover - mujoco is a core dependency
        raise ImportError("RGB-D generation needs MuJoCo: pip install mujoco==3.3.7") from e
    return mujoco


class OffscreenRenderer:
    """One offscreen GL context reused for many models (creating a context costs ~0.3 s on llvmpipe).

    Per model it builds an ``MjrContext`` and renders each camera twice: colour, then a segmentation pass
    whose depth buffer gives the metric depth (as :class:`mujoco.Renderer` does). Use as a context manager.
    """

    def __init__(self, max_size: int):
        mujoco = _import_mujoco()
        from mujoco import gl_context

        self._mj = mujoco
        self.max_size = int(max_size)
        try:
            self._gl = gl_context.GLContext(self.max_size, self.max_size)
            self._gl.make_current()
        except Exception as e:
            raise RuntimeError(
                f"MuJoCo offscreen rendering failed ({type(e).__name__}: {e}). Headless machines need "
                "MUJOCO_GL=egl (EGL libraries) or MUJOCO_GL=osmesa (apt-get install libosmesa6)"
            ) from e

    def close(self) -> None:
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def render(self, model: Any, data: Any, camera_ids: list[int], size: int):
        """Renders ``camera_ids``: ``rgb [V, S, S, 3]`` uint8, ``depth [V, S, S]`` float32 (metric z; far
        where empty), ``geom [V, S, S]`` int64 geom id per pixel (-1 none)."""
        mj = self._mj
        if self._gl is None:
            raise RuntimeError("OffscreenRenderer: render() after close()")
        if size > self.max_size or size > model.vis.global_.offwidth or size > model.vis.global_.offheight:
            raise ValueError(f"image size {size} exceeds the offscreen buffer ({self.max_size} / model)")
        self._gl.make_current()
        ctx = mj.MjrContext(model, mj.mjtFontScale.mjFONTSCALE_100.value)
        try:
            mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN.value, ctx)
            ctx.readDepthMap = mj.mjtDepthMap.mjDEPTH_ZEROFAR
            scene = mj.MjvScene(model, maxgeom=max(100, 2 * model.ngeom + 10))
            opt = mj.MjvOption()
            rect = mj.MjrRect(0, 0, size, size)
            extent = model.stat.extent
            zfar = np.float32(model.vis.map.zfar * extent)
            znear = np.float32(model.vis.map.znear * extent)
            c_coef = -(zfar + znear) / (zfar - znear)
            d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
            c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)  # reversed-Z, as in mujoco.Renderer
            d_coef = np.float32(-0.5) * d_coef
            V = len(camera_ids)
            rgb = np.zeros((V, size, size, 3), np.uint8)
            depth = np.zeros((V, size, size), np.float32)
            geom = np.full((V, size, size), -1, np.int64)
            buf_rgb = np.empty((size, size, 3), np.uint8)
            buf_d = np.empty((size, size), np.float32)
            cam = mj.MjvCamera()
            cam.type = mj.mjtCamera.mjCAMERA_FIXED
            for v, cid in enumerate(camera_ids):
                cam.fixedcamid = int(cid)
                mj.mjv_updateScene(model, data, opt, None, cam, mj.mjtCatBit.mjCAT_ALL.value, scene)
                mj.mjr_render(rect, scene, ctx)
                mj.mjr_readPixels(buf_rgb, None, rect, ctx)
                rgb[v] = buf_rgb[::-1]
                scene.flags[mj.mjtRndFlag.mjRND_SEGMENT] = True
                scene.flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
                mj.mjr_render(rect, scene, ctx)
                mj.mjr_readPixels(buf_rgb, buf_d, rect, ctx)
                scene.flags[mj.mjtRndFlag.mjRND_SEGMENT] = False
                scene.flags[mj.mjtRndFlag.mjRND_IDCOLOR] = False
                depth[v] = (d_coef / (buf_d[::-1].astype(np.float64) + c_coef)).astype(np.float32)
                seg = buf_rgb[::-1].astype(np.int64)
                segid = seg[..., 0] + seg[..., 1] * 256 + seg[..., 2] * 65536  # 0 = background
                lut = np.full(scene.ngeom + 1, -1, np.int64)
                for g in scene.geoms[: scene.ngeom]:  # loop over geoms (a handful), not pixels
                    if g.segid != -1 and g.objtype == mj.mjtObj.mjOBJ_GEOM:
                        lut[g.segid + 1] = g.objid
                geom[v] = lut[np.clip(segid, 0, scene.ngeom)]
            return rgb, depth, geom
        finally:
            ctx.free()


def render_scene(
    geoms: list[GeomSpec],
    cams: CameraConfig,
    *,
    table_size: tuple[float, float],
    table_rgba: np.ndarray,
    renderer: OffscreenRenderer | None = None,
) -> RenderedViews:
    """Renders colour, depth and instance labels of every camera of ``cams``.

    ``renderer``: a reusable :class:`OffscreenRenderer` (one is created and closed if None).
    """
    mujoco = _import_mujoco()
    cams.validate()
    xml = build_mjcf(geoms, cams, table_size=table_size, table_rgba=table_rgba)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    S = cams.image_size
    # geom id -> instance label (index 0 of the lookup is "no geom": -1)
    lut = np.full(model.ngeom + 1, -1, dtype=np.int64)
    lut[1 + mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")] = 0
    for g in geoms:
        lut[1 + mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g.name)] = g.label
    V = cams.n_views
    cids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, f"cam{v}") for v in range(V)]
    own = renderer is None
    r = OffscreenRenderer(S) if own else renderer
    try:
        rgb, d, geom = r.render(model, data, cids, S)
    finally:
        if own:
            r.close()
    labels = lut[geom + 1]
    ok = (labels >= 0) & np.isfinite(d) & (d > 0)
    for v in range(V):
        if not np.any(ok[v]):
            raise RuntimeError(f"rendering cam{v}: no valid depth (nothing in view, or a broken GL context)")
    depth = np.where(ok, d, 0.0).astype(np.float32)
    labels = np.where(ok, labels, -1)
    K = np.repeat(intrinsics_from_fovy(cams.fovy, S, S)[None], V, 0)
    T = np.repeat(np.eye(4)[None], V, 0)
    for v, cid in enumerate(cids):
        T[v, :3, :3] = data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[v, :3, 3] = data.cam_xpos[cid]
    return RenderedViews(rgb, depth, labels, K, T)
