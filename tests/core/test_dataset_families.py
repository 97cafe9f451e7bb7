"""Dataset families are declared by each dataset's registration and read by the voxel and image presets:
no family is guessed from a dataset's name.

``RUN_KEYS`` are the run keys (``dlp3d.core.train.config.run_key``: what a run computes) of every
registered dataset × model × preset, computed before the families were declared (when they were still
chosen by matching substrings of the name; the robot datasets' cpu keys at `c302ae5`, after the preset went
back to M = 12): declaring them changed no registered dataset's config.
"""

import json
import subprocess
import sys

import pytest

from dlp3d.core.data import registry
from dlp3d.core.data.families import DEFAULT_FAMILY, FAMILIES, dataset_family
from dlp3d.core.data.registry import DatasetSpec, get_dataset_spec
from dlp3d.core.presets import get_run_config

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)

FAMILY = {
    "2d-generic-shapes": "generic-shapes",
    "generic-shapes-occ": "generic-shapes",
    "generic-shapes-rgb": "generic-shapes",
    "generic-shapes-rgbd": "generic-shapes",
    "mimicgen": "mimicgen",
    "mimicgen-occ": "mimicgen",
    "mimicgen-rgbd": "mimicgen",
    "rgbd-scenes-v2": "rgbd-sd-v2",
    "rlbench": "generic-shapes",
    "robosuite-objects": "shapenet-scenes",
    "shapenet-scenes": "shapenet-scenes",
    "shapenet-scenes-occ": "shapenet-scenes",
}

# {dataset: {model: (smoke, cpu, paper)}}. Two preset changes since the families were introduced moved keys:
# 3D-DLP-VC on robot frames trains 8000 cpu steps (ba1c1e6: mimicgen, mimicgen-occ cpu), and AE / VAE take
# the budget of the 3D-DLP model of their modality on the same dataset (b833461: their paper keys off
# GenericShapes, and their mimicgen cpu keys); 3D-DLP-V on robot frames trains 8000 cpu steps too (2026-12-21:
# mimicgen and mimicgen-occ 3d-dlp-v cpu, and with it AE / VAE on mimicgen-occ cpu); 3D-DLP-VC on robot frames
# and 3D-DLP-V select from K = 16 proposals (2026-12-21 evening: mimicgen and mimicgen-occ 3d-dlp-vc and
# 3d-dlp-v cpu).
RUN_KEYS = {
    "2d-generic-shapes": {
        "2d-dlp": ("82b054cc987c", "420b5c01eac7", "78a3484da4ea"),
        "3d-dlp-d": ("de23198d16c3", "ca810402b062", "b9b1b4ce7497"),
        "ae": ("a71a0528980e", "3af11cea60d1", "a036c766285b"),
        "savi": ("e59c88814aab", "fea03d92545f", "50b4eba048ec"),
        "slate": ("44f3127f3e17", "6ca6a3fce76d", "ff082a273f56"),
        "vae": ("bfe15e6fb4e5", "32977fa81524", "c2f406e819b9"),
    },
    "generic-shapes-occ": {
        "3d-dlp-v": ("3c90a1c5a03f", "bd58317f3425", "277b1546cccb"),
        "3d-dlp-vc": ("d13ed50f2059", "c4124582a505", "9dcb97db3622"),
        "ae": ("0568843a9d93", "dc88acdc9d21", "67110816240f"),
        "vae": ("179af5208787", "60365bcd4568", "67eea17e9ddd"),
    },
    "generic-shapes-rgb": {
        "3d-dlp-v": ("03f0f10c627c", "621475d19976", "bee92d26327d"),
        "3d-dlp-vc": ("b2e4ebcb9ac9", "9003af5fc420", "d5ec51affe2f"),
        "ae": ("451ee9f89f99", "922cc9db2e45", "132cbb3d1cce"),
        "vae": ("2ef8afd71929", "101a901770be", "908496685e06"),
    },
    "generic-shapes-rgbd": {
        "2d-dlp": ("d8e11dbedab2", "49fd1145910f", "d37e4328d320"),
        "3d-dlp-d": ("3898b89a387c", "fed9807712b4", "3ca26609c123"),
        "ae": ("b25c0ab0ebeb", "2a9614265d03", "97af8f20a759"),
        "savi": ("d9f8913a2da5", "25c397a41579", "518d186d974e"),
        "slate": ("31e28e2221b8", "a9340915b3b9", "51008a53778d"),
        "vae": ("69fbe4930718", "f12cdbd2ef21", "df527f2fe7b3"),
    },
    "mimicgen": {
        "3d-dlp-v": ("4513f8d3aae9", "a8dd577005ac", "243c716aa991"),
        "3d-dlp-vc": ("6ec5c18b8e49", "b9cdaaaa65f3", "4d7cbf47a946"),
        "ae": ("80a1a3cea230", "efeacce3eced", "2b92ba240736"),
        "vae": ("89c55baf389c", "145f23f367d5", "10f72714ad4f"),
    },
    "mimicgen-occ": {
        "3d-dlp-v": ("4b2aefa8f436", "ed8b117cb8be", "ce80d9f36375"),
        "3d-dlp-vc": ("14f546d410e7", "c31729790e69", "d49ce3476746"),
        "ae": ("714c74df320b", "bf44a2b0bbba", "a209e9916a48"),
        "vae": ("de049a56c33f", "03a7099951ef", "bf3e5654667a"),
    },
    "mimicgen-rgbd": {
        "2d-dlp": ("92e585566289", "97f6a3ca68ed", "589d0170bc19"),
        "3d-dlp-d": ("98a4536f97ee", "6977473a1ae8", "47d35a2584dc"),
        "ae": ("60206774099e", "38487da43d80", "1dfa1330f226"),
        "savi": ("47d00a77e50e", "78bb31caa321", "9e70f6f07b6f"),
        "slate": ("e3e9c4480589", "c996a5d5a065", "ad5a54324b24"),
        "vae": ("06fdf7524b86", "2baff205c234", "043a66416bd0"),
    },
    "rgbd-scenes-v2": {
        "3d-dlp-v": ("ad7cb434382e", "8b574852e425", "86cb9ff761f0"),
        "3d-dlp-vc": ("ccf269b9f323", "0e536bdad0e3", "b47c9b068e86"),
        "ae": ("d6be210f66a7", "7ad92691f2d9", "b759bf2251a1"),
        "vae": ("9ccd2b4b4c64", "da790816e588", "de99503d5e03"),
    },
    "rlbench": {
        "3d-dlp-v": ("d7f877addbf2", "6715f08e4d61", "b16acf31d6cf"),
        "3d-dlp-vc": ("cf1d4a941144", "d2ae8cdacc40", "219e11eec9c5"),
        "ae": ("79acbfe17ee4", "0daffecb2368", "0ce9066784c1"),
        "vae": ("b7efb7d1509c", "eeb29b920935", "7f8aef4b7b35"),
    },
    "robosuite-objects": {
        "3d-dlp-v": ("3e7241c6aaa9", "2dcf1a9c0c83", "28f128441b0e"),
        "3d-dlp-vc": ("2513f91c9a8a", "750ed68bdd56", "c67677615e70"),
        "ae": ("bd27b2ad530b", "431b69f9ce25", "0bede7e9884d"),
        "vae": ("e30edb1ea909", "57245bae539c", "2a289f376314"),
    },
    "shapenet-scenes": {
        "3d-dlp-v": ("6ab447f638ce", "4f62c816337d", "4113e78d509f"),
        "3d-dlp-vc": ("be067a91a7c0", "5bcac48d6fec", "b40140bdf57f"),
        "ae": ("6a07d5961916", "fa506d0ef2cb", "f145bc33db1d"),
        "vae": ("f027f8c69f60", "43785cfddb09", "b92681be07e2"),
    },
    "shapenet-scenes-occ": {
        "3d-dlp-v": ("8af119d8b316", "c5a47cce098c", "7f5f7e057481"),
        "3d-dlp-vc": ("4be3b32af152", "20d12ae12018", "acad4dee789a"),
        "ae": ("b7ff23c8cde2", "46587d403932", "928f25d79aae"),
        "vae": ("a6d2ea5c54f2", "054a1f2431b2", "f28ff55d54af"),
    },
}


_BUILTIN = """
import json
from dlp3d.core.data.families import dataset_family
from dlp3d.core.data.registry import get_dataset_spec, list_registered
from dlp3d.core.models.registry import get_model_entry, list_models
from dlp3d.core.presets import get_run_config, list_presets
from dlp3d.core.train.config import run_key

families, keys = {}, {}
for d in list_registered():
    families[d] = dataset_family(d)
    for m in list_models():
        if get_dataset_spec(d).kind in get_model_entry(m).kinds:
            keys.setdefault(d, {})[m] = [run_key(get_run_config(m, d, p)) for p in list_presets()]
print(json.dumps({"presets": list_presets(), "families": families, "run_keys": keys}))
"""


@pytest.fixture(scope="module")
def builtin() -> dict:
    """Families and run keys of the built-in datasets, computed in a fresh interpreter (other test modules
    register datasets and models of their own in this one)."""
    out = subprocess.run([sys.executable, "-c", _BUILTIN], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


def test_every_registered_dataset_declares_the_family_it_had(builtin):
    assert builtin["families"] == FAMILY
    assert set(FAMILY.values()) == set(FAMILIES)


def test_every_registered_dataset_keeps_its_run_configs(builtin):
    assert builtin["presets"] == ["smoke", "cpu", "paper"]
    assert {d: {m: tuple(k) for m, k in ms.items()} for d, ms in builtin["run_keys"].items()} == RUN_KEYS


def test_an_unknown_family_is_refused():
    with pytest.raises(ValueError, match="unknown family 'kitchen'"):
        DatasetSpec("x", "voxels", 3, load=print, is_available=lambda root: False, family="kitchen")


def _import(root, name: str, kind: str) -> None:
    """A dataset imported under ``root`` as ``dlp3d-eval data ply`` / ``rgbd`` leaves it (its manifest)."""
    d = root / name
    d.mkdir(parents=True)
    info = {"from": "ply" if kind == "voxels" else "rgbd", "channels": "rgb"}
    (d / "manifest.json").write_text(json.dumps({"name": name, "kind": kind, "imported": info}))


@pytest.fixture
def kitchen(tmp_path, monkeypatch):
    """``kitchen-scenes`` (RGB-D) and ``kitchen-voxels`` imported under the default data root."""
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path))
    monkeypatch.setattr(registry, "_IMPORTED", {})
    _import(tmp_path, "kitchen-scenes", "rgbd")
    _import(tmp_path, "kitchen-voxels", "voxels")


def test_an_imported_dataset_named_like_a_robot_task_gets_the_generic_defaults(kitchen):
    """'kitchen' was one of the substrings that made the image presets pick MimicGen's column."""
    for name in ("kitchen-scenes", "kitchen-voxels"):
        assert get_dataset_spec(name).family == DEFAULT_FAMILY == dataset_family(name) == "generic-shapes"
    generic = get_run_config("3d-dlp-d", "generic-shapes-rgbd", "paper").model
    robot = get_run_config("3d-dlp-d", "mimicgen-rgbd", "paper").model
    ours = get_run_config("3d-dlp-d", "kitchen-scenes", "paper").model
    fields = ("n_particles", "beta_kl", "beta_obj", "fg_mults")
    assert [getattr(ours, f) for f in fields] == [getattr(generic, f) for f in fields]
    assert [getattr(ours, f) for f in fields] != [getattr(robot, f) for f in fields]
    # the voxel presets: the generic column, and no robot-frame fields at the cpu preset
    vox = get_run_config("3d-dlp-vc", "kitchen-voxels", "paper").model
    assert vox.n_particles == get_run_config("3d-dlp-vc", "generic-shapes-rgb", "paper").model.n_particles
    assert vox.n_particles != get_run_config("3d-dlp-vc", "mimicgen", "paper").model.n_particles
    cpu = get_run_config("3d-dlp-vc", "kitchen-voxels", "cpu").model
    assert get_run_config("3d-dlp-vc", "mimicgen", "cpu").model.static_background
    assert not cpu.static_background


def test_a_name_no_registration_has_is_in_the_default_family():
    from dlp3d.core.models.image.presets import paper_model_fields
    from dlp3d.core.models.voxel.presets import paper_model_config

    assert dataset_family("robosuite-kitchen-v9") == DEFAULT_FAMILY
    assert paper_model_fields("robosuite-kitchen-v9") == paper_model_fields("generic-shapes-rgbd")
    assert paper_model_config("mimicgen-mine", "rgb") == paper_model_config("generic-shapes-rgb", "rgb")
