"""Foundation: strict configs, atomic/checksummed I/O, registries and the CLI skeleton."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

from dlp3d.core.config import Config, ConfigError, apply_overrides, config_hash, doc, from_dict, to_dict
from dlp3d.core.io import (
    CorruptFileError,
    atomic_write,
    atomic_write_json,
    read_json,
    sha256_bytes,
    sha256_file,
)


@dataclass
class _Inner(Config):
    width: int = doc(32, "channels")
    ratios: tuple[int, ...] = doc((1, 2), "multipliers")


@dataclass
class _Outer(Config):
    lr: float = doc(8e-5, "learning rate")
    name: str = doc("x", "a name")
    mode: Literal["rgb", "occ"] = doc("rgb", "variant")
    bf16: bool = doc(False, "autocast")
    inner: _Inner = doc(_Inner, "nested", factory=True)
    maybe: int | None = doc(None, "optional")


def test_config_roundtrip_and_hash_stable():
    cfg = _Outer(lr=1e-3, inner=_Inner(width=8, ratios=(1, 4)))
    d = to_dict(cfg)
    assert d["inner"] == {"width": 8, "ratios": [1, 4]}
    back = from_dict(_Outer, json.loads(json.dumps(d)))
    assert back == cfg
    assert config_hash(back) == config_hash(cfg)
    assert config_hash(cfg.replace(lr=2e-3)) != config_hash(cfg)


@pytest.mark.parametrize(
    "data, needle",
    [
        ({"lr": "fast"}, "_Outer.lr"),
        ({"learning_rate": 1.0}, "unknown field(s) ['learning_rate']"),
        ({"inner": {"widht": 3}}, "_Outer.inner: unknown field(s) ['widht']"),
        ({"mode": "rgbd"}, "_Outer.mode"),
        ({"bf16": 3}, "_Outer.bf16"),
        ({"inner": {"ratios": [1, "a"]}}, "_Outer.inner.ratios[1]"),
        ({"maybe": 1.5}, "_Outer.maybe"),
    ],
)
def test_config_errors_name_the_field(data, needle):
    with pytest.raises(ConfigError) as e:
        from_dict(_Outer, data)
    assert needle in str(e.value)


def test_config_overrides():
    cfg = apply_overrides(_Outer(), ["lr=0.5", "inner.width=4", "mode=occ", "maybe=null"])
    assert cfg.lr == 0.5 and cfg.inner.width == 4 and cfg.mode == "occ" and cfg.maybe is None
    with pytest.raises(ConfigError, match="unknown field 'nope'"):
        apply_overrides(_Outer(), ["inner.nope=1"])


def test_atomic_write_leaves_old_file_on_failure(tmp_path: Path):
    p = tmp_path / "a" / "f.json"
    atomic_write_json(p, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_write(p) as f:
            f.write(b'{"v": 2')  # half-written
            raise RuntimeError("killed")
    assert read_json(p) == {"v": 1}
    assert [x.name for x in p.parent.iterdir()] == ["f.json"]  # no temp files left behind


def test_read_json_corrupt_names_path(tmp_path: Path):
    p = tmp_path / "bad.json"
    p.write_text('{"a": ')
    with pytest.raises(CorruptFileError) as e:
        read_json(p)
    assert str(p) in str(e.value) and "regenerate" in str(e.value)


def test_sha256_helpers(tmp_path: Path):
    p = tmp_path / "x.bin"
    p.write_bytes(b"abc")
    assert sha256_file(p) == sha256_bytes(b"abc")
    assert sha256_bytes(b"abc").startswith("ba7816bf")


def test_cli_help_lists_commands():
    exe = Path(sys.executable).parent / "dlp3d-eval"
    out = subprocess.run(
        [str(exe), "--help"], capture_output=True, text=True, env={**os.environ}, timeout=120
    )
    assert out.returncode == 0, out.stderr
    for cmd in ("data", "train", "recon", "policy", "leaderboard", "view", "edit"):
        assert cmd in out.stdout


def test_registries_report_unknown_names():
    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.core.models.registry import UnknownModelError, get_model_entry

    with pytest.raises(UnknownModelError, match="unknown model 'nope'"):
        get_model_entry("nope")
    with pytest.raises(KeyError, match="unknown dataset 'nope'"):
        get_dataset_spec("nope")
