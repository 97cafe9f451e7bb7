"""Atomic, checksummed file writes and integrity checks.

Everything dlp3d persists (checkpoints, caches, result files, leaderboard tables) goes through
:func:`atomic_write` (temporary file in the same directory + ``fsync`` + ``os.replace``), so a process killed
at any point leaves either the old file or the new one, never half of one. Files that a later run trusts carry
a SHA-256 (see :func:`write_json_with_checksum` / :func:`sha256_file`) and a format version; a mismatch raises
:class:`CorruptFileError` naming the path and what to do.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

__all__ = [
    "CorruptFileError",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "parse_json",
    "read_json",
    "sha256_file",
    "sha256_bytes",
]


class CorruptFileError(RuntimeError):
    """A file on disk is truncated, corrupt or of an unknown format version."""

    def __init__(self, path: str | os.PathLike, problem: str, remedy: str | None = None):
        self.path = Path(path)
        self.problem = problem
        remedy = remedy or "delete it and re-run the command that produced it to regenerate it"
        super().__init__(f"{self.path}: {problem}. To fix: {remedy}.")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[BinaryIO]:
    """Context manager yielding a file object; on success the file atomically replaces ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2) -> None:
    """Writes JSON with sorted keys (byte-stable for identical content) atomically."""
    atomic_write_text(path, json.dumps(obj, indent=indent, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Reads JSON, raising :class:`CorruptFileError` (not a bare JSONDecodeError) on a bad file."""
    path = Path(path)
    return parse_json(path.read_bytes(), path)


def parse_json(data: bytes, path: str | os.PathLike) -> Any:
    """JSON from the bytes of ``path`` (already read, e.g. checksummed), with :func:`read_json`'s errors."""
    try:
        return json.loads(data.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFileError(Path(path), f"not valid JSON ({e})") from e


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
