"""Rerun recordings (.rrd, rerun-sdk 0.23.1) of a decomposition, an RGB-D decomposition, or a latent edit.

Entity layout (voxel coordinates are normalised (x, y, z) in [-1, 1], as the models use them):

    <root>/input                      Points3D: occupied input voxels, coloured (occupancy: grey)
    <root>/recon                      Points3D: predicted occupied voxels (‖RGB‖ > 0.1 or p > 0.5), coloured
    <root>/particles/masks/p<i>       Points3D: the voxels (input- or predicted-occupied) whose largest mask
                                      share is particle i, at least 0.1, in particle i's colour
    <root>/particles/keypoints        Points3D: each particle's keypoint, labelled p<i> (+ presence)
    <root>/particles/boxes            Boxes3D: centre = keypoint, size = scale (z_s, full box side)
    <root>/background                 Points3D: the voxels whose largest mask is the background, coloured

RGB-D (per view v; image coordinates in pixels):

    <root>/view<v>/rgb, /recon_rgb            Image
    <root>/view<v>/depth, /recon_depth        DepthImage (metres)
    <root>/view<v>/masks                      SegmentationImage (entity index, background = E)
    <root>/view<v>/particles/p<i>             Points2D: the pixels whose largest mask share is particle i
    <root>/view<v>/background                 Points2D: the pixels whose largest mask is the background
    <root>/view<v>/keypoints, /boxes          Points2D, Boxes2D

Particle i has the same colour (:func:`dlp3d.eval.viz.scene.particle_colors`) in its voxels/pixels, its
keypoint and its box, and in the PNG figures. :func:`record_decomposition` logs every sample of the batch on
the time line ``sample`` (the dataset index) and saves a default blueprint that lays the views out side by
side: input | reconstruction (with keypoints and boxes) | particles coloured by particle (with keypoints and
boxes; RGB-D: drawn over the input image) | background (RGB-D: the same per view, plus the two depth
images). ``<root>`` is ``world`` for a decomposition and ``world/before`` / ``world/after`` for
:func:`log_edit` (its blueprint: before | after).
Verify a file with :func:`verify_recording` (the SDK's own ``rerun rrd verify`` and ``rerun rrd print``);
:func:`recording_point_counts` reads it back (``rerun.dataframe``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from .scene import entity_assignment, particle_colors, sample_of, to_np, voxel_centres, voxel_points

__all__ = [
    "record_decomposition",
    "log_decomposition",
    "log_edit",
    "verify_recording",
    "open_recording",
    "decomposition_blueprint",
    "recording_point_counts",
    "blueprint_views",
    "rerun_command",
    "MASK_THRESHOLD",
]

#: a voxel/pixel belongs to the particle with the largest mask share when that share is at least this
MASK_THRESHOLD = 0.1
TIMELINE = "sample"
PIXEL_RADIUS = 0.71  # a pixel's dot covers its whole square (half its diagonal)


def open_recording(path: str | os.PathLike, name: str = "dlp3d", blueprint=None, app: str = "dlp3d"):
    """A rerun RecordingStream saving to ``path`` (parent folders created), with ``blueprint`` as the file's
    layout (default and active). Call ``close_recording`` after.

    ``app`` is rerun's application id: the viewer keeps one active layout per application, so recordings
    with different layouts (voxel / RGB-D decompositions, edits) get their own ids
    (``dlp3d-voxels``, ``dlp3d-rgbd``, ``dlp3d-edit``), and a file opened into a running viewer shows its
    own layout."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(app, recording_id=name)
    rec.save(str(path), default_blueprint=blueprint)
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
    return rec


def close_recording(rec) -> None:
    rec.flush(blocking=True)
    rec.disconnect()


def _pred_occupied(rec_vox: np.ndarray, occ_prob: np.ndarray | None) -> np.ndarray:
    if occ_prob is not None:
        return occ_prob[0] > 0.5
    if rec_vox.shape[0] == 1:
        return rec_vox[0] > 0.5
    return np.linalg.norm(rec_vox, axis=0) > 0.1


def _u8(c: np.ndarray) -> np.ndarray:
    return (np.clip(c, 0, 1) * 255).astype(np.uint8)


class _Logger:
    """Logs entities either statically or at the current time; a per-particle entity that was logged for an
    earlier sample and is empty now is cleared, so the time line never shows a stale particle."""

    def __init__(self, rec, static: bool, logged: set[str] | None):
        self.rec, self.static, self.logged = rec, static, logged if logged is not None else set()

    def log(self, path: str, value) -> None:
        self.rec.log(path, value, static=self.static)
        self.logged.add(path)

    def clear(self, path: str) -> None:
        import rerun as rr

        if path in self.logged and not self.static:
            self.rec.log(path, rr.Clear(recursive=False))


def _log_particles_3d(lg: _Logger, root: str, kp, sc, pres) -> None:
    import rerun as rr

    if kp is None:
        return
    labels = [f"p{i}" + (f" ({pres[i]:.2f})" if pres is not None else "") for i in range(kp.shape[0])]
    cols = _u8(particle_colors(kp.shape[0]))
    lg.log(f"{root}/particles/keypoints", rr.Points3D(kp, radii=0.03, labels=labels, colors=cols))
    if sc is not None:
        lg.log(
            f"{root}/particles/boxes",
            rr.Boxes3D(centers=kp, half_sizes=np.abs(sc) / 2, labels=labels, colors=cols),
        )


def log_decomposition(
    rec,
    root: str,
    x,
    out,
    *,
    kind: str,
    batch: dict | None = None,
    sample: int = 0,
    static: bool = True,
    logged: set[str] | None = None,
) -> None:
    """Logs one sample's input and decomposition under ``root`` into an open recording ``rec``.

    x: the batch's ``x`` (``[B, C, ...]``); out: a ``ReconOutput``; batch: the collated batch (RGB-D needs its
    ``depth``, ``near``, ``far``; voxels use ``occ``). ``static=False`` logs at the recording's current time
    (the caller sets it); ``logged`` collects the entity paths logged so far (to clear stale particles).
    """
    import rerun as rr

    lg = _Logger(rec, static, logged)
    i = sample
    xv = to_np(x[i])
    recon = to_np(out.recon[i])
    masks = to_np(sample_of(out.entity_masks, i))
    bg = to_np(sample_of(out.bg_mask, i))
    kp = to_np(sample_of(out.keypoints, i))
    sc = to_np(sample_of(out.scales, i))
    pres = to_np(sample_of(getattr(out, "presence", None), i))
    if kind == "voxels":
        occ = (
            to_np(batch["occ"][i])[0] > 0.5
            if batch is not None and "occ" in batch
            else (np.linalg.norm(xv, axis=0) > 0 if xv.shape[0] == 3 else xv[0] > 0.5)
        )
        radius = 0.5 / occ.shape[0]
        pos, col = voxel_points(xv, occ)
        lg.log(f"{root}/input", rr.Points3D(pos, colors=col, radii=radius))
        occ_prob = to_np(sample_of(getattr(out, "occupancy", None), i))
        pocc = _pred_occupied(recon, occ_prob)
        pos, col = voxel_points(np.clip(recon, 0, 1), pocc)
        lg.log(f"{root}/recon", rr.Points3D(pos, colors=col, radii=radius))
        _log_particles_3d(lg, root, kp, sc, pres)
        if masks is not None:
            E = masks.shape[0]
            a = entity_assignment(masks, bg, pocc | occ, thresh=MASK_THRESHOLD)
            pal = _u8(particle_colors(E))
            centres = voxel_centres(occ.shape)
            for e in range(E):
                path, sel = f"{root}/particles/masks/p{e}", a == e
                if sel.any():
                    n = int(sel.sum())
                    lg.log(path, rr.Points3D(centres[sel], colors=np.tile(pal[e], (n, 1)), radii=radius))
                else:
                    lg.clear(path)
            shown = recon if recon.shape[0] == 3 else xv
            if bg is not None and (a == E).any():
                pos, col = voxel_points(np.clip(shown, 0, 1), a == E)
                lg.log(f"{root}/background", rr.Points3D(pos, colors=col, radii=radius))
            else:
                lg.clear(f"{root}/background")
        return
    # ---- RGB-D: x [4, H, W] or [V, 4, H, W]
    views = xv[None] if xv.ndim == 3 else xv
    recs = recon[None] if recon.ndim == 3 else recon
    near = float(to_np(batch["near"]).reshape(-1)[i]) if batch is not None and "near" in batch else 0.0
    far = float(to_np(batch["far"]).reshape(-1)[i]) if batch is not None and "far" in batch else 1.0
    for v in range(views.shape[0]):
        vr = f"{root}/view{v}"
        H, W = views.shape[-2:]
        lg.log(f"{vr}/rgb", rr.Image(_u8(np.moveaxis(views[v, :3], 0, -1))))
        lg.log(f"{vr}/recon_rgb", rr.Image(_u8(np.moveaxis(recs[v, :3], 0, -1))))
        lg.log(
            f"{vr}/depth", rr.DepthImage((near + views[v, 3] * (far - near)).astype(np.float32), meter=1.0)
        )
        lg.log(
            f"{vr}/recon_depth",
            rr.DepthImage((near + np.clip(recs[v, 3], 0, 1) * (far - near)).astype(np.float32), meter=1.0),
        )
        if masks is not None and views.shape[0] == 1 and masks.shape[-2:] == (H, W):
            E = masks.shape[0]
            a = entity_assignment(masks, bg, np.ones((H, W), bool), thresh=MASK_THRESHOLD)
            lg.log(f"{vr}/masks", rr.SegmentationImage(np.where(a < 0, E, a).astype(np.uint16)))
            pal = _u8(particle_colors(E))
            for e in range(E):
                path = f"{vr}/particles/p{e}"
                rows, cols_ = np.nonzero(a == e)
                if rows.size:
                    pix = np.stack([cols_ + 0.5, rows + 0.5], 1)
                    lg.log(path, rr.Points2D(pix, colors=np.tile(pal[e], (rows.size, 1)), radii=PIXEL_RADIUS))
                else:
                    lg.clear(path)
            rows, cols_ = np.nonzero(a == E)
            if bg is not None and rows.size:
                pix = np.stack([cols_ + 0.5, rows + 0.5], 1)
                colour = _u8(np.moveaxis(recs[v, :3], 0, -1)[rows, cols_])
                lg.log(f"{vr}/background", rr.Points2D(pix, colors=colour, radii=PIXEL_RADIUS))
            else:
                lg.clear(f"{vr}/background")
        if kp is not None and views.shape[0] == 1 and kp.shape[-1] == 2:
            px = (kp + 1) / 2 * np.array([W, H])
            labels = [f"p{j}" for j in range(kp.shape[0])]
            pal = _u8(particle_colors(kp.shape[0]))
            lg.log(f"{vr}/keypoints", rr.Points2D(px, radii=1.5, labels=labels, colors=pal))
            if sc is not None:
                lg.log(
                    f"{vr}/boxes",
                    rr.Boxes2D(
                        centers=px, sizes=np.abs(sc) / 2 * np.array([W, H]), labels=labels, colors=pal
                    ),
                )


def decomposition_blueprint(kind: str, n_views: int = 1, root: str = "/world"):
    """The default layout of a decomposition recording: the views side by side (see the module docstring),
    the time line over the samples open below.

    (RGB-D: the particles are drawn over the input image, which frames that view like the others; explicit
    ``VisualBounds2D`` would do it too, but rerun-sdk 0.23.1 cannot build them with numpy < 2.)"""
    import rerun.blueprint as rrb

    if kind == "voxels":
        marks = [f"{root}/particles/keypoints", f"{root}/particles/boxes"]
        row = rrb.Horizontal(
            rrb.Spatial3DView(name="input", origin=root, contents=[f"{root}/input"]),
            rrb.Spatial3DView(name="reconstruction", origin=root, contents=[f"{root}/recon", *marks]),
            rrb.Spatial3DView(
                name="particles (colour = particle)", origin=root, contents=[f"{root}/particles/**"]
            ),
            rrb.Spatial3DView(name="background", origin=root, contents=[f"{root}/background"]),
        )
        return rrb.Blueprint(row, rrb.TimePanel(expanded=True), collapse_panels=False)

    def view2d(name: str, origin: str, contents: list[str]):
        return rrb.Spatial2DView(name=name, origin=origin, contents=contents)

    rows = []
    for v in range(n_views):
        vr = f"{root}/view{v}"
        marks = [f"{vr}/keypoints", f"{vr}/boxes"]
        rows.append(
            rrb.Horizontal(
                view2d(f"view {v}: input", vr, [f"{vr}/rgb"]),
                view2d("reconstruction", vr, [f"{vr}/recon_rgb", *marks]),
                view2d("particles (colour = particle)", vr, [f"{vr}/rgb", f"{vr}/particles/**", *marks]),
                view2d("background", vr, [f"{vr}/background"]),
                view2d("depth", vr, [f"{vr}/depth"]),
                view2d("reconstructed depth", vr, [f"{vr}/recon_depth"]),
            )
        )
    return rrb.Blueprint(rrb.Vertical(*rows), rrb.TimePanel(expanded=True), collapse_panels=False)


def record_decomposition(
    path: str | os.PathLike,
    batch: dict,
    out,
    *,
    kind: str,
    sample: int | None = None,
    name: str = "decomposition",
) -> Path:
    """Writes ``path`` (.rrd): the decomposition of every sample of the batch (or only ``sample``) on the time
    line ``sample`` (the batch's dataset ``index`` where it has one), with the side-by-side blueprint."""
    x = batch["x"]
    n_views = 1 if kind == "voxels" or x.dim() == 4 else int(x.shape[1])
    bp = decomposition_blueprint(kind, n_views)
    rec = open_recording(path, name, blueprint=bp, app=f"dlp3d-{kind}")
    index = batch.get("index")
    logged: set[str] = set()
    try:
        for i in range(int(x.shape[0])) if sample is None else [int(sample)]:
            t = int(to_np(index).reshape(-1)[i]) if index is not None else i
            rec.set_time(TIMELINE, sequence=t)
            log_decomposition(
                rec, "world", x, out, kind=kind, batch=batch, sample=i, static=False, logged=logged
            )
    finally:
        close_recording(rec)
    return Path(path)


def log_edit(
    path: str | os.PathLike,
    batch: dict,
    before,
    after,
    *,
    kind: str = "voxels",
    sample: int = 0,
    name: str = "edit",
    edited: list[int] | None = None,
) -> Path:
    """Writes a before/after recording of a latent edit: ``world/before/...`` and ``world/after/...``.

    before, after: ``ReconOutput`` of the original and the edited particles (``after.recon`` is the edited
    scene; its keypoints/scales show the moved/scaled particles). ``edited``: indices of the edited particles,
    also logged as ``world/edited`` (their keypoints before → after as arrows).
    """
    import rerun as rr
    import rerun.blueprint as rrb

    views = [
        rrb.Spatial3DView(name=f"{tag}", origin="/world", contents=[f"/world/{tag}/**", "/world/edited"])
        if kind == "voxels"
        else rrb.Spatial2DView(name=f"{tag}", origin=f"/world/{tag}/view0")
        for tag in ("before", "after")
    ]
    bp = rrb.Blueprint(rrb.Horizontal(*views), collapse_panels=False)
    rec = open_recording(path, name, blueprint=bp, app="dlp3d-edit")
    try:
        log_decomposition(rec, "world/before", batch["x"], before, kind=kind, batch=batch, sample=sample)
        edited_x = after.recon
        log_decomposition(
            rec,
            "world/after",
            edited_x,
            after,
            kind=kind,
            batch=None if kind == "voxels" else batch,
            sample=sample,
        )
        if edited and before.keypoints is not None and after.keypoints is not None:
            k0 = to_np(before.keypoints[sample])[edited]
            k1 = to_np(after.keypoints[sample])[edited]
            if k0.shape[-1] == 3:
                rec.log(
                    "world/edited",
                    rr.Arrows3D(origins=k0, vectors=k1 - k0, labels=[f"p{e}" for e in edited]),
                    static=True,
                )
    finally:
        close_recording(rec)
    return Path(path)


def _rerun_cli() -> str:
    cand = Path(sys.executable).parent / "rerun"
    if cand.exists():
        return str(cand)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the `rerun` command (installed with rerun-sdk) is not on PATH")
    return found


def verify_recording(path: str | os.PathLike, timeout: float = 60) -> set[str]:
    """Checks ``path`` with the SDK's ``rerun rrd verify`` and returns the entity paths ``rerun rrd print``
    lists. Raises ``ValueError`` if verification fails."""
    cli = _rerun_cli()
    kw = dict(capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    v = subprocess.run([cli, "rrd", "verify", str(path)], **kw)
    if v.returncode != 0:
        raise ValueError(f"{path}: `rerun rrd verify` failed: {v.stderr.strip() or v.stdout.strip()}")
    p = subprocess.run([cli, "rrd", "print", str(path)], **kw)
    if p.returncode != 0:
        raise ValueError(f"{path}: `rerun rrd print` failed: {p.stderr.strip()}")
    found = set(re.findall(r" - (/\S+) - columns:", p.stdout))
    return {e for e in found if not re.match(_BLUEPRINT_PATHS, e)}


#: entity paths of the blueprint store (the layout), which :func:`verify_recording` leaves out
_BLUEPRINT_PATHS = r"/(view|viewport|container|time_panel|blueprint_panel|selection_panel|top_panel)(/|$)"


def blueprint_views(path: str | os.PathLike, timeout: float = 60) -> int:
    """How many views the recording's saved blueprint lays out (0: none saved), from ``rerun rrd print``."""
    kw = dict(capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    p = subprocess.run([_rerun_cli(), "rrd", "print", str(path)], **kw)
    if p.returncode != 0:
        raise ValueError(f"{path}: `rerun rrd print` failed: {p.stderr.strip()}")
    return len(set(re.findall(r" - (/view/[0-9a-f-]+) - columns: ", p.stdout)))  # one entity per view


def recording_point_counts(path: str | os.PathLike) -> dict[str, dict[int, int]]:
    """Reads a recording back (``rerun.dataframe``): ``{entity: {sample: number of points}}`` for every entity
    logged with positions (Points3D / Points2D) on the ``sample`` time line; 0 where it was cleared."""
    import rerun as rr

    rec = rr.dataframe.load_recording(str(path))
    table = rec.view(index=TIMELINE, contents="/**").select().read_all()
    samples = table[TIMELINE].to_pylist()
    out: dict[str, dict[int, int]] = {}
    for col in table.column_names:
        m = re.fullmatch(r"(/.+):Position[23]D", col)
        if not m:
            continue
        counts = {}
        for t, v in zip(samples, table[col].to_pylist()):
            if v is not None:
                counts[int(t)] = len(v)
        out[m.group(1)] = counts
    return out


def rerun_command(path: str | os.PathLike) -> str:
    """The shell command that opens ``path`` in the rerun viewer (the venv's ``rerun`` when there is one)."""
    try:
        cli = _rerun_cli()
    except FileNotFoundError:
        cli = "rerun"
    import shlex

    return f"{shlex.quote(cli)} {shlex.quote(str(Path(path).resolve()))}"


def has_display() -> bool:
    """Whether a viewer window can open here: macOS/Windows, or an X11/Wayland display on Linux."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
