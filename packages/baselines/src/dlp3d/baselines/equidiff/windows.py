"""EquiDiff training data: one voxel observation and the next ``H`` actions per sample."""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["VoxelWindows"]


class VoxelWindows:
    """Episodes of ``voxels [T, C, D, H, W]`` (uint8 preferred: 4x less memory), ``proprio [T, P]`` and
    ``action [T, A]``; sample ``i`` = frame ``i``'s observation and the next ``H`` actions (edge-padded)."""

    def __init__(self, episodes: Sequence[dict[str, torch.Tensor]], horizon: int):
        if not episodes:
            raise ValueError("VoxelWindows: no episodes")
        vox, prop, act, starts = [], [], [], []
        off = 0
        for e, ep in enumerate(episodes):
            n = int(ep["action"].shape[0])
            if n == 0 or ep["voxels"].shape[0] != n or ep["proprio"].shape[0] != n:
                raise ValueError(
                    f"VoxelWindows: episode {e} has {ep['voxels'].shape[0]} voxel frames, "
                    f"{ep['proprio'].shape[0]} proprio and {n} actions (need equal, > 0)"
                )
            vox.append(torch.as_tensor(ep["voxels"]))
            prop.append(torch.as_tensor(ep["proprio"]).float())
            a = torch.as_tensor(ep["action"]).float()
            act.append(torch.cat([a, a[-1:].expand(horizon - 1, -1)]))
            starts.append(off + torch.arange(n))
            off += n + horizon - 1
        self.voxels = torch.cat(vox)
        self.proprio = torch.cat(prop)
        self.actions = torch.cat(act)
        self.action_starts = torch.cat(starts)
        self.horizon = horizon

    def __len__(self) -> int:
        return int(self.voxels.shape[0])

    def batch(self, idx: torch.Tensor, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Samples ``idx [B]`` -> ``voxels [B, C, D, H, W]``, ``proprio [B, P]``, ``action [B, H, A]``
        (deterministic: ``generator`` is not used)."""
        a_idx = self.action_starts[idx][:, None] + torch.arange(self.horizon)[None]
        return {"voxels": self.voxels[idx], "proprio": self.proprio[idx], "action": self.actions[a_idx]}

    def all_actions(self) -> torch.Tensor:
        """``[N, A]``: each frame's own action (no padding)."""
        return self.actions[self.action_starts]
