"""Language path: offline token states + mask, caching per string, CLIP's clear error, policy masking."""

import numpy as np
import pytest
import torch

from dlp3d.policy.ec_diffuser import ECDiffuserConfig, PINTDenoiser, WindowSampler
from dlp3d.policy.language import (
    LanguageCache,
    MissingWeightsError,
    build_text_encoder,
    sample_paraphrase,
)

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)


@pytest.fixture(scope="module")
def minilm():
    return build_text_encoder("all-minilm-l6-v2", max_tokens=16)


def test_minilm_token_states_and_mask(minilm):
    states, mask = minilm.encode(["stack the red cube on the green cube", "open the drawer"])
    assert states.shape == (2, 16, 384) and mask.shape == (2, 16) and mask.dtype == torch.bool
    n0, n1 = int(mask[0].sum()), int(mask[1].sum())
    assert n0 > n1 >= 3  # [CLS] ... [SEP]; the longer sentence has more tokens
    assert torch.all(mask[0, :n0]) and not torch.any(mask[0, n0:])
    assert torch.all(states[1, n1:] == 0) and states[1, :n1].abs().sum() > 0
    # a sentence's token states do not depend on what it is batched with (padding is masked in BERT)
    alone, _ = minilm.encode(["open the drawer"])
    assert torch.allclose(alone[0, :n1], states[1, :n1], atol=1e-4)
    # different instructions give different states
    assert not torch.allclose(states[0, 1], states[1, 1])
    long = " ".join(["block"] * 40)
    s, m = minilm.encode([long])
    assert m.sum() == 16  # truncated to max_tokens
    with pytest.raises(ValueError, match="empty"):
        minilm.encode([""])


def test_cache_encodes_each_string_once(minilm, tmp_path):
    cache = LanguageCache(minilm, cache_dir=tmp_path)
    a, ma = cache.get(["open the drawer", "close the jar", "open the drawer"])
    assert cache.n_encoded == 2 and a.shape[0] == 3
    assert torch.equal(a[0], a[2])
    cache.get(["close the jar"])
    assert cache.n_encoded == 2
    # a fresh cache object reads the disk cache instead of encoding
    cache2 = LanguageCache(minilm, cache_dir=tmp_path)
    b, mb = cache2.get(["close the jar"])
    assert cache2.n_encoded == 0 and torch.equal(b[0], a[1]) and torch.equal(mb[0], ma[1])
    states, mask, ids = cache.table([["open the drawer", "pull the drawer open"], ["close the jar"]])
    assert states.shape[0] == 3 and ids == [[0, 1], [2]]


def test_clip_absent_fails_clearly(monkeypatch, tmp_path):
    monkeypatch.delenv("DLP3D_CLIP_DIR", raising=False)
    with pytest.raises(MissingWeightsError, match="DLP3D_CLIP_DIR"):
        build_text_encoder("clip-vit-b32")
    with pytest.raises(MissingWeightsError, match="not found at"):
        build_text_encoder("clip-vit-b32", clip_dir=tmp_path / "nope")
    with pytest.raises(ValueError, match="unknown text encoder"):
        build_text_encoder("gpt")


def test_paraphrase_sampling_and_language_windows(minilm):
    rng = np.random.default_rng(0)
    ps = ["a", "b", "c"]
    draws = {sample_paraphrase(ps, rng) for _ in range(50)}
    assert draws == set(ps)
    cache = LanguageCache(minilm)
    lang = cache.table([["open the drawer", "pull the drawer open"], ["close the jar"]])
    eps = [
        {"action": torch.randn(5, 7), "particles": torch.randn(5, 3, 12)},
        {"action": torch.randn(4, 7), "particles": torch.randn(4, 3, 12)},
    ]
    w = WindowSampler(eps, horizon=3, language=lang)
    b = w.batch(torch.arange(len(w)).repeat(8), generator=torch.Generator().manual_seed(0))
    assert b["lang"].shape == (8 * 9, 16, 384) and b["lang_mask"].shape == (8 * 9, 16)
    ep = w.episode_of[torch.arange(len(w)).repeat(8)]
    # episode 1 always gets its single instruction; episode 0 gets both paraphrases
    assert torch.equal(b["lang"][ep == 1][0], lang[0][2])
    ep0 = b["lang"][ep == 0][:, 1]
    assert any(not torch.equal(ep0[0], r) for r in ep0)
    # windows past the episode end repeat the last frame
    last = w.batch(torch.tensor([4]))
    assert torch.equal(last["action"][0, 1], eps[0]["action"][4])
    # padding masked end to end in a language-conditioned denoiser
    net = PINTDenoiser(
        ECDiffuserConfig(
            bg_dim=0, language_dim=384, horizon=3, n_exe_steps=1, hidden_dim=32, n_layers=1, n_heads=2
        )
    ).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    x = {k: v[:2] for k, v in b.items() if k in ("action", "particles")}
    x["proprio"] = torch.randn(2, 3, 10)
    t = torch.tensor([0, 2])
    y = net(x, t, b["lang"][:2], b["lang_mask"][:2])
    junk = b["lang"][:2].clone()
    junk[~b["lang_mask"][:2]] = 7.0
    y2 = net(x, t, junk, b["lang_mask"][:2])
    assert torch.allclose(y["action"], y2["action"], atol=1e-5)
