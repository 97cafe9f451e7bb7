"""Our model/dataset names ↔ the paper's names and tables (what the leaderboard groups by)."""

from __future__ import annotations

__all__ = [
    "PAPER_METHOD",
    "paper_method",
    "paper_dataset",
    "recon_table",
    "DEFAULT_METHODS",
    "default_methods",
]

PAPER_METHOD = {
    "3d-dlp-vc": "3D-DLP-VC",
    "3d-dlp-v": "3D-DLP-V",
    "3d-dlp-d": "3D-DLP-D",
    "2d-dlp": "2D-DLP",
    "ae": "AE",
    "vae": "VAE",
    "savi": "SAVi",
    "slate": "SLATE",
}

#: Default methods per dataset kind (models absent from this checkout are reported and skipped).
DEFAULT_METHODS = {
    "rgb_voxels": ["3d-dlp-vc", "ae", "vae"],
    "occupancy_voxels": ["3d-dlp-v", "ae", "vae"],
    "rgbd": ["3d-dlp-d", "ae", "vae", "savi", "slate"],
}


def paper_method(method: str) -> str:
    return PAPER_METHOD.get(method, method)


def paper_dataset(name: str, tags: tuple[str, ...] = ()) -> str:
    """The paper's name for our dataset, as its registration declares it (a ``paper:<Name>`` spec tag), else
    our name: nothing is guessed from the name, so a dataset the paper does not have (an imported one) is
    never put next to a paper dataset's rows. Ours are regenerated locally, not the authors' files: the
    leaderboard always prints our dataset name next to the paper's."""
    for t in tags:
        if t.startswith("paper:"):
            return t.removeprefix("paper:")
    return name


def modality(kind: str, channels: int) -> str:
    if kind == "voxels":
        return "rgb_voxels" if channels == 3 else "occupancy_voxels"
    return "rgbd"


def default_methods(kind: str, channels: int) -> list[str]:
    return list(DEFAULT_METHODS[modality(kind, channels)])


def recon_table(kind: str, channels: int, method: str) -> str:
    """The paper table a reconstruction result belongs to."""
    mod = modality(kind, channels)
    if mod == "rgbd":
        return "slot_comparison_rgbd" if method in ("savi", "slate") else "recon_rgbd"
    return "recon_rgb_voxels" if mod == "rgb_voxels" else "recon_occupancy_voxels"
