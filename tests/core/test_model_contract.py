"""One contract for every registered reconstruction model (parametrised over ``list_models()``, so a model
added to the registry is covered without editing this file): at the smoke preset on a tiny in-memory batch of
each data form it accepts — the loss terms are finite and include ``loss``, one backward step gives finite
gradients, ``reconstruct`` follows the :class:`ReconOutput` protocol, the same seed builds the same model,
and a state-dict round trip reproduces the reconstruction exactly. A data form a model does not accept fails
at build time with an error that names the channels."""

import pytest
import torch

from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.registry import get_model_entry, list_models
from dlp3d.core.presets import get_run_config
from dlp3d.core.train.config import DatasetInfo

R, S = 16, 32  # voxel side, image side (the smoke presets' sizes)

# (data form, registered dataset whose smoke preset to use, kind, channels, spatial shape)
FORMS = {
    "rgb-voxels": ("generic-shapes-rgb", "voxels", 3, (R, R, R)),
    "occ-voxels": ("generic-shapes-occ", "voxels", 1, (R, R, R)),
    "rgbd": ("generic-shapes-rgbd", "rgbd", 4, (S, S)),
}


def _batch(form: str, b: int = 2) -> dict:
    g = torch.Generator().manual_seed(0)
    _, kind, ch, shape = FORMS[form]
    if kind == "voxels":
        occ = torch.zeros(b, 1, *shape)
        occ[:, :, 4:9, 3:8, 5:10] = 1.0  # one box per sample, coloured differently
        occ[1:, :, 9:13, 9:13, 2:6] = 1.0
        rgb = torch.rand(b, 3, 1, 1, 1, generator=g) * occ
        x = rgb if ch == 3 else occ
        return {"x": x, "occ": occ, "labels": occ[:, 0].long() - 1, "index": torch.arange(b)}
    coarse = torch.rand(b, 4, 4, 4, generator=g)
    x = coarse.repeat_interleave(S // 4, -1).repeat_interleave(S // 4, -2)
    return {"x": x, "valid": torch.ones(b, 1, S, S, dtype=torch.bool), "index": torch.arange(b)}


def _registered() -> list[str]:
    """The suite's and plugins' models (not the ``test-*`` fixtures other test modules register)."""
    return [n for n in list_models() if not n.startswith("test-")]


def _cases():
    out = []
    for name in _registered():
        kinds = get_model_entry(name).kinds
        for form, (_, kind, _, _) in FORMS.items():
            if kind in kinds:
                out.append((name, form))
    return out


def _build(name: str, form: str, seed: int = 0):
    dataset, kind, ch, shape = FORMS[form]
    cfg = get_run_config(name, dataset, "smoke")
    info = DatasetInfo(name=dataset, kind=kind, channels=ch, spatial_shape=shape, num_train=2)
    torch.manual_seed(seed)
    return get_model_entry(name).build(cfg.model, info)


def test_every_model_is_covered():
    names = {n for n, _ in _cases()}
    assert names == set(_registered()) and {"3d-dlp-vc", "3d-dlp-v", "3d-dlp-d", "ae"} <= names


@pytest.mark.parametrize("name, form", _cases())
def test_model_contract(name, form):
    try:
        model = _build(name, form)
    except (ValueError, TypeError) as e:  # a voxel model for the other channel count: a clear refusal
        assert form.endswith("voxels") and "channel" in str(e).lower(), e
        other = "occ-voxels" if form == "rgb-voxels" else "rgb-voxels"
        _build(name, other)  # ... and it does build for the other form
        return
    batch = _batch(form)
    model.train()
    torch.manual_seed(1)
    out = model(batch)
    terms = model.loss(batch, out)
    assert "loss" in terms and terms["loss"].shape == ()
    assert all(torch.isfinite(torch.as_tensor(v)).all() for v in terms.values()), terms
    terms["loss"].backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)

    model.eval()
    rec = model.reconstruct(batch)
    # the layout of the model's target: the input, or the channels it reconstructs (2D-DLP: RGB of RGB-D)
    target = model.target(batch) if hasattr(model, "target") else batch["x"]
    assert isinstance(rec, ReconOutput) and rec.recon.shape == target.shape
    assert torch.isfinite(rec.recon).all()
    spatial = batch["x"].shape[2:]
    if rec.entity_masks is not None:
        assert rec.entity_masks.shape[0] == 2 and rec.entity_masks.shape[2:] == spatial
        assert 0.0 <= float(rec.entity_masks.min()) and float(rec.entity_masks.max()) <= 1.0 + 1e-5
    if rec.bg_mask is not None:
        assert rec.bg_mask.shape == (2, 1, *spatial)

    twin = _build(name, form).eval()  # the same seed builds the same weights ...
    assert torch.equal(twin.reconstruct(batch).recon, _build(name, form).eval().reconstruct(batch).recon)
    fresh = _build(name, form, seed=7).eval()  # ... and a state-dict round trip restores them exactly
    fresh.load_state_dict(model.state_dict())
    assert torch.equal(fresh.reconstruct(batch).recon, rec.recon)
