"""Pretrained checkpoints shipped in the repository, loadable by name: ``pretrained:<method>/<dataset>``.

Why: a newcomer should see a trained model's decomposition in minutes, without training one first. Each
packaged checkpoint is a folder under the pretrained root (``<repo>/pretrained/``, or ``$DLP3D_PRETRAINED``)::

    pretrained/3d-dlp-vc/generic-shapes-rgb/
        model.safetensors    the trainer's weights, byte for byte
        trainer_state.json   the trainer's state (loss history, data order); byte for byte
        config.json          the trainer's signed checkpoint config (run config, dataset info, git revision,
                             the SHA-256 of each file the trainer wrote); byte for byte
        manifest.json        what this module adds: the name, the SHA-256 and size of each file above, the
                             training command, the training code's git revision, the data checksum, the
                             result metrics the checkpoint scored (and the result file's own checksum), and a
                             checksum of manifest.json itself

The optimiser state (``optim.safetensors``, ~2x the weights) is left out: a pretrained checkpoint is for
evaluating, viewing, editing and as a frozen policy representation, not for resuming its training.

Loading (:func:`resolve_pretrained`, and through it every ``--checkpoint`` of the suite: see
:func:`dlp3d.core.train.checkpoint.resolve_checkpoint`) verifies the manifest's checksum, every file's size
and SHA-256 against the manifest, ``config.json``'s own signature and that the weights are the very ones the
trainer listed in it; anything else raises :class:`~dlp3d.core.io.CorruptFileError` naming the file. An
unknown name raises :class:`UnknownPretrainedError` listing the known ones. :func:`pack_pretrained` writes a
folder from a finished run's checkpoint atomically (a temporary folder renamed into place).

This module is in ``core`` (it imports nothing from the other packages), so that the trainer's loaders can
accept the names; the ``dlp3d-eval pretrained`` command (pack / list / eval) is in ``eval``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

from dlp3d.core.io import CorruptFileError, parse_json, read_json, sha256_bytes

__all__ = [
    "PREFIX",
    "MANIFEST",
    "SCHEMA",
    "PACKED_FILES",
    "UnknownPretrainedError",
    "pretrained_root",
    "is_pretrained_name",
    "list_pretrained",
    "is_pretrained_dir",
    "verify_pretrained",
    "resolve_pretrained",
    "read_pretrained",
    "pack_pretrained",
]

PREFIX = "pretrained:"
MANIFEST = "manifest.json"
SCHEMA = "dlp3d.pretrained"
FORMAT_VERSION = 1
#: the trainer's files a pretrained folder keeps (byte for byte); ``optim.safetensors`` is left out
PACKED_FILES = ("model.safetensors", "trainer_state.json", "config.json")
_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9._-]*/[a-z0-9][a-z0-9._-]*$")


class UnknownPretrainedError(FileNotFoundError):
    """No pretrained checkpoint of that name; the message lists the known names."""


def pretrained_root(root: str | os.PathLike | None = None) -> Path:
    """Where the pretrained folders are: ``root`` if given, else ``$DLP3D_PRETRAINED``, else the checkout's
    ``pretrained/`` (found from this file's location), else ``./pretrained``."""
    if root is not None:
        return Path(root)
    env = os.environ.get("DLP3D_PRETRAINED")
    if env:
        return Path(env).expanduser()
    here = Path(__file__).resolve()
    if len(here.parents) > 5:  # <repo>/packages/core/src/dlp3d/core/pretrained.py
        repo = here.parents[5]
        if (repo / "packages" / "core").is_dir():
            return repo / "pretrained"
    return Path("pretrained")


def is_pretrained_name(spec: str | os.PathLike) -> bool:
    """True for ``"pretrained:<method>/<dataset>"`` (what a ``--checkpoint`` flag may be given)."""
    return isinstance(spec, (str, os.PathLike)) and os.fspath(spec).startswith(PREFIX)


def _strip(name: str) -> str:
    return name[len(PREFIX) :] if name.startswith(PREFIX) else name


def list_pretrained(root: str | os.PathLike | None = None) -> list[str]:
    """Names (``<method>/<dataset>``) of the folders under the pretrained root that have a manifest (not
    verified; :func:`verify_pretrained` does that)."""
    base = pretrained_root(root)
    if not base.is_dir():
        return []
    return sorted(p.parent.relative_to(base).as_posix() for p in base.glob(f"*/*/{MANIFEST}") if p.is_file())


def is_pretrained_dir(path: str | os.PathLike) -> bool:
    """A folder written by :func:`pack_pretrained` (it has a manifest.json and no optimiser state)."""
    p = Path(path)
    return (p / MANIFEST).is_file() and not (p / "optim.safetensors").exists()


def _manifest_checksum(m: dict[str, Any]) -> str:
    body = {k: v for k, v in m.items() if k != "checksum"}
    return sha256_bytes(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())


def _remedy(path: Path) -> str:
    return (
        f"restore {path} from git (`git checkout -- {path}`) or re-pack it from its run with "
        "`dlp3d-eval pretrained pack`"
    )


def verify_pretrained(path: str | os.PathLike) -> dict[str, Any]:
    """Checks a pretrained folder; returns its manifest or raises :class:`CorruptFileError`."""
    return _verified(Path(path))[0]


def _verified(p: Path) -> tuple[dict[str, Any], dict[str, bytes]]:
    """``(manifest, {file: bytes})`` of a pretrained folder, each file read once.

    Checked: the manifest's schema, version and own checksum; each listed file's size and SHA-256;
    ``config.json``'s signature (as the trainer checks it); and that the weights and trainer state are the
    bytes the trainer listed in ``config.json``."""
    from dlp3d.core.train.checkpoint import _meta_checksum, verify_listed_files

    mpath = p / MANIFEST
    if not mpath.is_file():
        raise CorruptFileError(mpath, "missing (not a pretrained checkpoint folder)", _remedy(p))
    m = read_json(mpath)
    if not isinstance(m, dict) or m.get("schema") != SCHEMA:
        raise CorruptFileError(mpath, f'not a pretrained manifest (no "schema": "{SCHEMA}")', _remedy(p))
    if m.get("format_version") != FORMAT_VERSION:
        raise CorruptFileError(
            mpath,
            f"manifest format_version {m.get('format_version')!r}, expected {FORMAT_VERSION}",
            _remedy(p),
        )
    if m.get("checksum") != _manifest_checksum(m):
        raise CorruptFileError(mpath, "checksum mismatch (the manifest was edited or damaged)", _remedy(p))
    files = m.get("files") or {}
    blobs = verify_listed_files(p, files, PACKED_FILES, mpath, "pretrained checkpoint", _remedy(p))
    meta = parse_json(blobs["config.json"], p / "config.json")
    if not isinstance(meta, dict) or meta.get("checksum") != _meta_checksum(meta):
        raise CorruptFileError(p / "config.json", "checkpoint config signature mismatch", _remedy(p))
    for fname in ("model.safetensors", "trainer_state.json"):
        if (meta.get("files") or {}).get(fname, {}).get("sha256") != files[fname]["sha256"]:
            raise CorruptFileError(
                p / fname, "not the file the trainer wrote (config.json lists another SHA-256)", _remedy(p)
            )
    return m, blobs


def resolve_pretrained(name: str, root: str | os.PathLike | None = None, *, verify: bool = True) -> Path:
    """The verified folder of ``pretrained:<method>/<dataset>`` (the prefix is optional); ``verify=False``
    for a caller that verifies the folder itself right after (the checkpoint loader), so its files are read
    and hashed once.

    Raises :class:`UnknownPretrainedError` (listing the known names) or :class:`CorruptFileError`."""
    short = _strip(str(name))
    base = pretrained_root(root)
    known = list_pretrained(base)
    if short not in known:
        listing = (
            ", ".join(PREFIX + k for k in known) or "none (package one with `dlp3d-eval pretrained pack`)"
        )
        raise UnknownPretrainedError(
            f"unknown pretrained checkpoint {PREFIX}{short!s} under {base}; known: {listing}"
        )
    path = base / short
    if verify:
        verify_pretrained(path)
    return path


def read_pretrained(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, bytes]]:
    """``(config.json content, {file: bytes})`` of a verified pretrained folder, for the checkpoint loader."""
    p = Path(path)
    _, blobs = _verified(p)
    return parse_json(blobs.pop("config.json"), p / "config.json"), blobs


def pack_pretrained(
    checkpoint: str | os.PathLike,
    name: str,
    *,
    provenance: dict[str, Any],
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> Path:
    """Writes ``<root>/<name>/`` from a trainer checkpoint (a ``step_*`` folder or a run folder).

    ``name`` must be ``<method>/<dataset>`` of the checkpoint's own model and dataset, so a name never lies
    about what it holds. ``provenance`` goes into the manifest as is (the eval command fills in the training
    command, the result metrics, the data checksum). The checkpoint is verified first; the folder is written
    under a temporary name and renamed into place, so a killed pack leaves nothing or a complete folder. An
    existing folder is replaced only with ``overwrite=True``."""
    from dlp3d.core.train.checkpoint import git_revision, resolve_checkpoint, verify_checkpoint

    short = _strip(str(name))
    if not _NAME_RE.match(short):
        raise ValueError(f"name {name!r}: expected <method>/<dataset>, e.g. 3d-dlp-vc/generic-shapes-rgb")
    src = resolve_checkpoint(checkpoint)
    meta = verify_checkpoint(src)
    rc = meta["run_config"]
    want = f"{rc['model_name']}/{rc['data']['dataset']}"
    if short != want:
        raise ValueError(f"name {short!r} does not match the checkpoint: it holds {want!r}; name it {want}")
    base = pretrained_root(root)
    final = base / short
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final} exists; pass overwrite (--overwrite) to replace it")
    blobs = {f: (src / f).read_bytes() for f in PACKED_FILES}
    manifest: dict[str, Any] = {
        "schema": SCHEMA,
        "format_version": FORMAT_VERSION,
        "name": short,
        "method": rc["model_name"],
        "dataset": rc["data"]["dataset"],
        "preset": rc.get("preset"),
        "seed": rc["train"].get("seed"),
        "step": meta["step"],
        "config_hash": meta.get("config_hash"),
        "git_revision": meta.get("git_revision"),
        "data_checksum": (meta.get("dataset_info") or {}).get("data_checksum"),
        "source_checkpoint": str(src),
        "packed_git_revision": git_revision(),
        "packed_unix": time.time(),
        "omitted": ["optim.safetensors"],
        **provenance,
        "files": {f: {"sha256": sha256_bytes(b), "bytes": len(b)} for f, b in blobs.items()},
    }
    manifest["checksum"] = _manifest_checksum(manifest)
    blobs[MANIFEST] = (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{final.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        for f, b in blobs.items():
            with open(tmp / f, "wb") as fh:
                fh.write(b)
                fh.flush()
                os.fsync(fh.fileno())
        trash = None
        if final.exists():
            trash = final.parent / f".trash-{final.name}-{uuid.uuid4().hex[:8]}"
            os.rename(final, trash)
        os.rename(tmp, final)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    verify_pretrained(final)
    return final
