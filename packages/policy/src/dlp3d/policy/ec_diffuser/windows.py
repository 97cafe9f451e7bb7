"""Training windows over token trajectories, gathered in vectorised batches.

Every frame of every episode starts one window of ``H`` slots; windows that run past the episode's end are
padded by repeating the episode's last frame (observation and action), as in Diffusion Policy.
Batches are gathered by index arithmetic on the concatenated (edge-padded) episodes — no per-sample Python.
Language: each episode holds a set of instruction paraphrases (string ids into a cached table of encoded
strings); each drawn window samples one of its episode's paraphrases.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["WindowSampler"]


class WindowSampler:
    """``episodes``: sequence of mappings with ``action [T, A]``, ``particles [T, M, F]`` and optionally
    ``proprio [T, P]``, ``bg [T, G]`` (all episodes the same set of streams and widths, T >= 1).

    ``language``: optional ``(states [S, L, Dl], mask [S, L] bool, episode_strings)`` where
    ``episode_strings[e]`` lists the string ids (rows of ``states``) of episode ``e``'s paraphrases.
    """

    def __init__(
        self,
        episodes: Sequence[dict[str, torch.Tensor]],
        horizon: int,
        language: tuple[torch.Tensor, torch.Tensor, Sequence[Sequence[int]]] | None = None,
    ):
        if len(episodes) == 0:
            raise ValueError("WindowSampler: no episodes")
        keys = [k for k in ("action", "particles", "proprio", "bg") if k in episodes[0]]
        if "action" not in keys or "particles" not in keys:
            raise KeyError(
                f"WindowSampler: episodes need 'action' and 'particles' (have {sorted(episodes[0])})"
            )
        self.horizon = horizon
        self.keys = keys
        flat: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
        starts, ep_of = [], []
        offset = 0
        for e, ep in enumerate(episodes):
            n = int(ep["action"].shape[0])
            if n == 0:
                raise ValueError(f"WindowSampler: episode {e} is empty")
            for k in keys:
                v = torch.as_tensor(ep[k]).float()
                if v.shape[0] != n:
                    raise ValueError(
                        f"WindowSampler: episode {e}: {k!r} has {v.shape[0]} frames, action has {n}"
                    )
                pad = v[-1:].expand(horizon - 1, *v.shape[1:])
                flat[k].append(torch.cat([v, pad], 0))
            starts.append(offset + torch.arange(n))
            ep_of.append(torch.full((n,), e))
            offset += n + horizon - 1
        self.data = {k: torch.cat(v, 0) for k, v in flat.items()}
        self.starts = torch.cat(starts)
        self.episode_of = torch.cat(ep_of)
        self.n_episodes = len(episodes)
        self.language = None
        if language is not None:
            states, mask, ep_strings = language
            if len(ep_strings) != len(episodes):
                raise ValueError(
                    f"WindowSampler: {len(ep_strings)} episode instruction lists for {len(episodes)} episodes"
                )
            if any(len(s) == 0 for s in ep_strings):
                raise ValueError("WindowSampler: an episode has no instruction string")
            kmax = max(len(s) for s in ep_strings)
            table = torch.zeros(len(ep_strings), kmax, dtype=torch.long)
            for e, s in enumerate(ep_strings):
                table[e, : len(s)] = torch.as_tensor(list(s))
            self.language = (
                states.float(),
                mask.bool(),
                table,
                torch.as_tensor([len(s) for s in ep_strings]),
            )

    def __len__(self) -> int:
        return int(self.starts.numel())

    def episodes(self) -> list[dict[str, torch.Tensor]]:
        """The unpadded episodes (for fitting the normaliser)."""
        out = []
        for e in range(self.n_episodes):
            idx = self.starts[self.episode_of == e]
            out.append({k: v[idx] for k, v in self.data.items()})
        return out

    def batch(
        self, indices: torch.Tensor, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Windows ``indices [B]`` -> ``action [B, H, A]``, ``particles [B, H, M, F]``, ... (+ ``lang``,
        ``lang_mask`` with one paraphrase sampled per window)."""
        idx = self.starts[indices][:, None] + torch.arange(self.horizon)[None]
        out = {k: v[idx] for k, v in self.data.items()}
        if self.language is not None:
            states, mask, table, counts = self.language
            ep = self.episode_of[indices]
            pick = (
                (torch.rand(len(indices), generator=generator) * counts[ep]).long().clamp_max(counts[ep] - 1)
            )
            sid = table[ep, pick]
            out["lang"] = states[sid]
            out["lang_mask"] = mask[sid]
        return out
