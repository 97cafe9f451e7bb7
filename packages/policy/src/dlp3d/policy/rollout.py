"""Closed-loop rollouts: live capture -> (fuse -> voxelise ->) encode -> plan -> execute -> replan.

Protocol (the paper's MimicGen protocol, :class:`RolloutConfig`):

- every step of perception is live: both static cameras (``agentview``, ``sideview``) are rendered at the
  simulator's current state, fused, cropped to the representation's workspace box (the box it was trained
  on, :mod:`dlp3d.policy.workspace`; EquiDiff: the task's box) and voxelised (3D-DLP, EquiDiff), or
  used as images (2D-DLP single/multi-view); the frozen representation encodes them in eval mode;
- the policy plans a window and the first ``n_exe_steps`` actions are executed, then it replans;
- an episode ends at the environment's own success check (``env._check_success()``) or after ``max_steps``
  (500) environment steps;
- **nothing else acts**: no scripted grasp, gripper or arm intervention of any kind;
- seeds ``{42, 123, 456}`` x ``n_rollouts`` (50 in the paper preset) random initial states: rollout ``i`` of
  seed ``s`` uses episode seed ``s * 10000 + i`` (object placement and robot noise) and a diffusion-noise
  generator seeded with the same number; per-seed success rates and their mean ± std are reported.

With a :class:`RolloutRecorder` every plan's imagined future (the denoised particles, decoded by the
representation's decoder) is logged to a rerun recording next to the executed frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from dlp3d.core.allocator import tune_malloc
from dlp3d.core.config import Config, ConfigError, doc

from .ec_diffuser import ECDiffuserPolicy
from .tokens_dataset import Representation

__all__ = [
    "RolloutConfig",
    "ParticleAgent",
    "StateAgent",
    "VoxelAgent",
    "RolloutRecorder",
    "run_episode",
    "evaluate_seeds",
    "episode_seed",
    "SeedResult",
]


@dataclass
class RolloutConfig(Config):
    seeds: list[int] = doc(lambda: [42, 123, 456], "evaluation seeds", factory=True)
    n_rollouts: int = doc(50, "rollouts per seed (paper: 50)")
    max_steps: int = doc(500, "environment steps per episode at most")
    image_size: int = doc(128, "camera image side for the live capture")

    def validate(self) -> None:
        if not self.seeds or self.n_rollouts <= 0 or self.max_steps <= 0:
            raise ConfigError("RolloutConfig: need seeds, n_rollouts > 0 and max_steps > 0")


def episode_seed(seed: int, i: int) -> int:
    """Episode seed of rollout ``i`` of evaluation seed ``seed``."""
    return int(seed) * 10_000 + int(i)


class RolloutRecorder:
    """A rerun recording of executed frames (fused voxels, camera images) and imagined plans."""

    def __init__(self, path: str | Path, application_id: str = "dlp3d-rollout", keep_frames: bool = False):
        """``keep_frames``: also keep each episode's first-camera image at every replan in memory
        (``frames[(seed, episode)]``, for :meth:`write_strips`)."""
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id)
        self.rec.save(str(self.path))
        self.plan_index = 0
        self.keep_frames = keep_frames
        self.frames: dict[tuple[int, int], list[np.ndarray]] = {}
        self.seed = 0

    @staticmethod
    def _grid_points(grid: np.ndarray, occ: np.ndarray, pmin: np.ndarray, pmax: np.ndarray, thr: float = 0.5):
        """Voxel grid ``[3, N, N, N]`` + occupancy ``[N, N, N]`` -> world points and colours."""
        d, h, w = np.nonzero(occ > thr)
        n = np.asarray(occ.shape, dtype=np.float64)
        size = (pmax - pmin) / n[::-1]
        xyz = pmin + (np.stack([w, h, d], -1) + 0.5) * size
        rgb = (np.clip(grid[:, d, h, w].T, 0, 1) * 255).astype(np.uint8)
        return xyz, rgb

    def log_executed(self, env_step: int, episode: int, obs_ctx: dict[str, Any]) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("env_step", sequence=env_step)
        rec.set_time("episode", sequence=episode)
        rec.set_time("seed", sequence=self.seed)
        grid = obs_ctx.get("grid")
        if grid is not None:
            xyz, rgb = self._grid_points(grid[:3], grid[3], obs_ctx["pmin"], obs_ctx["pmax"])
            rec.log("executed/voxels", rr.Points3D(xyz, colors=rgb, radii=0.004))
        images = obs_ctx.get("images", {})
        for name, img in images.items():  # JPEG: a recording of many episodes stays a few MB
            rec.log(f"executed/camera/{name}", rr.Image(img).compress(jpeg_quality=80))
        if self.keep_frames and images:
            self.frames.setdefault((self.seed, episode), []).append(next(iter(images.values())))

    def write_strips(self, out_dir: str | Path, runs: Sequence[SeedResult], n: int = 6) -> list[Path]:
        """PNG strips of ``n`` evenly spaced kept frames (first camera) of the first successful and the
        first failed episode of ``runs`` (those that exist): ``strip_success_seed<S>_ep<I>.png`` /
        ``strip_failure_...``. Returns the files written."""
        from PIL import Image

        out: list[Path] = []
        for want, label in ((True, "success"), (False, "failure")):
            hit = next(((r.seed, i) for r in runs for i, ok in r.indexed() if ok == want), None)
            if hit is None or not self.frames.get(hit):
                continue
            fr = self.frames[hit]
            pick = [fr[int(round(j))] for j in np.linspace(0, len(fr) - 1, min(n, len(fr)))]
            path = Path(out_dir) / f"strip_{label}_seed{hit[0]}_ep{hit[1]}.png"
            Image.fromarray(np.concatenate(pick, axis=1)).save(path, optimize=True)
            out.append(path)
        return out

    def log_plan(
        self,
        env_step: int,
        rep: Representation,
        plan_particles: torch.Tensor,
        plan_bg: torch.Tensor | None,
        obs_ctx: dict[str, Any],
        exe: int,
    ) -> None:
        """Decodes each slot of one plan (``particles [H, M, F]``) and logs it at ``env_step + slot``."""
        rr, rec = self.rr, self.rec
        h = plan_particles.shape[0]
        bg = plan_bg if plan_bg is not None else torch.zeros(h, 0)
        dec = rep.decode_tokens(plan_particles, bg)
        recon = dec["recon"].float().cpu().numpy()
        cover = dec["fg_cover"][:, 0].float().cpu().numpy() if "fg_cover" in dec else None
        k = self.plan_index
        self.plan_index += 1
        for s in range(h):
            rec.set_time("env_step", sequence=env_step + s)
            base = f"imagined/plan_{k:04d}"
            if rep.method == "3d-dlp":
                # the voxels the plan's particles paint (the background, the same in every plan, left out);
                # without a coverage: every decoded voxel that is not black
                occ = (cover[s] > 0.5) if cover is not None else (recon[s].max(0) > 0.05)
                occ = occ.astype(np.float32)
                xyz, rgb = self._grid_points(recon[s], occ, obs_ctx["pmin"], obs_ctx["pmax"])
                rec.log(f"{base}/voxels", rr.Points3D(xyz, colors=rgb, radii=0.004))
                pos = plan_particles[s, :, :3].cpu().numpy()
                lo, hi = obs_ctx["pmin"], obs_ctx["pmax"]
                rec.log(f"{base}/particles", rr.Points3D(lo + (pos + 1) / 2 * (hi - lo), radii=0.01))
            else:
                img = np.clip(recon[s], 0, 1)
                img = img.reshape(-1, *img.shape[-3:]) if img.ndim > 3 else img[None]
                for v in range(img.shape[0]):
                    rec.log(f"{base}/view{v}", rr.Image((img[v].transpose(1, 2, 0) * 255).astype(np.uint8)))
            rec.log(f"{base}/executed", rr.Scalars(float(s < exe)))

    def close(self) -> None:
        self.rec.flush()


def _capture(env, resolution: int, images: bool, workspace=None):
    """Live observation of a robosuite env (both cameras, fused and voxelised when ``resolution > 0``) or of
    an env exposing ``capture_frame(resolution)`` (RLBench). Returns ``(grid [4, N, N, N] | None,
    proprio [10], {camera: rgb [H, W, 3]}, recorder context)``.

    ``workspace``: the box to fuse into (a :class:`dlp3d.policy.workspace.Workspace`, the representation's);
    default the task's box."""
    if hasattr(env, "capture_frame"):
        from .rlbench import SCENE_BOUNDS

        fr = env.capture_frame(max(resolution, 1))
        ctx = {"pmin": np.asarray(SCENE_BOUNDS[0]), "pmax": np.asarray(SCENE_BOUNDS[1]), "images": fr.images}
        if resolution > 0:
            ctx["grid"] = fr.grid
        return (fr.grid if resolution > 0 else None), fr.proprio, fr.images, ctx
    from .envs import capture_cameras, proprio

    spec = env.dlp3d_task
    box = spec if workspace is None else workspace
    if workspace is not None and workspace.task != spec.name:
        raise ValueError(f"live capture: workspace of task {workspace.task!r} in a {spec.name!r} env")
    ctx: dict[str, Any] = {"pmin": np.asarray(box.pmin), "pmax": np.asarray(box.pmax)}
    if resolution > 0:
        from .frames.fuse import frame_from_env

        fr = frame_from_env(
            env, resolutions=(resolution,), with_labels=False, pmin=ctx["pmin"], pmax=ctx["pmax"]
        )
        grid = fr.grids[resolution].grid  # RGBO [4, N, N, N]
        imgs = {n: c.rgb for n, c in fr.cameras.items()}  # the fused cameras, for a recording's frames
        ctx.update(grid=grid, images=imgs)
        return grid, fr.proprio, imgs, ctx
    cams = capture_cameras(env)
    imgs = {n: c.rgb for n, c in cams.items()}
    ctx["images"] = imgs
    return None, proprio(env), imgs, ctx


class ParticleAgent:
    """EC-Diffuser on a frozen particle representation (3d-dlp, 2d-dlp, 2d-dlp-mv), optional language."""

    def __init__(self, rep: Representation, policy: ECDiffuserPolicy, lang: tuple | None = None):
        self.rep = rep
        self.policy = policy.eval()
        self.lang = lang  # (states [1, L, D], mask [1, L]) encoded once per episode by the caller
        self.n_exe = policy.cfg.n_exe_steps

    def observe(self, env) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        res = self.rep.resolution if self.rep.method == "3d-dlp" else 0
        grid, prop, images, ctx = _capture(env, res, self.rep.method != "3d-dlp", self.rep.workspace)
        if self.rep.method == "3d-dlp":
            x = torch.from_numpy(grid[None, :3].copy())
            occ = torch.from_numpy(grid[None, 3:4].copy())
            tokens, bg = self.rep.encode(x, occ)
        else:
            rgb = np.stack([images[c] for c in self.rep.cameras])[None]
            tokens, bg = self.rep.encode(self.rep.images_to_input(rgb))
        # streams the policy does not use (e.g. bg when bg_dim = 0) are ignored by plan()
        obs = {"particles": tokens, "bg": bg, "proprio": torch.as_tensor(prop, dtype=torch.float32)[None]}
        return obs, ctx

    def act(self, obs: dict[str, torch.Tensor], generator: torch.Generator):
        dev = next(self.policy.parameters()).device
        lang, mask = (None, None) if self.lang is None else (self.lang[0].to(dev), self.lang[1].to(dev))
        plan = self.policy.plan({k: v.to(dev) for k, v in obs.items()}, lang, mask, generator=generator)
        return plan.actions[0].cpu().numpy(), plan


class StateAgent:
    """EC-Diffuser on simulator-state tokens (the ``oracle`` method, :mod:`dlp3d.policy.oracle`): no cameras,
    the same token function as the training data's replay of the demos' stored states."""

    def __init__(self, policy: ECDiffuserPolicy, images: bool = False):
        """``images``: also render the cameras into the context at every replan (for a recording; the
        policy never sees them; the env must render)."""
        self.policy = policy.eval()
        self.n_exe = policy.cfg.n_exe_steps
        self.rep = None
        self.images = images

    def observe(self, env) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        from .oracle import state_observation

        spec = env.dlp3d_task
        obs = state_observation(env)
        ctx: dict[str, Any] = {"pmin": np.asarray(spec.pmin), "pmax": np.asarray(spec.pmax)}
        if self.images:
            from .envs import capture_cameras

            ctx["images"] = {n: c.rgb for n, c in capture_cameras(env).items()}
        return obs, ctx

    def act(self, obs: dict[str, torch.Tensor], generator: torch.Generator):
        dev = next(self.policy.parameters()).device
        plan = self.policy.plan({k: v.to(dev) for k, v in obs.items()}, generator=generator)
        return plan.actions[0].cpu().numpy(), plan


class VoxelAgent:
    """A voxel policy (EquiDiff) on the live fused RGB grid."""

    def __init__(self, policy, resolution: int):
        self.policy = policy.eval()
        self.resolution = resolution
        self.n_exe = policy.cfg.n_exe_steps
        self.rep = None

    def observe(self, env):
        grid, prop, _, ctx = _capture(env, self.resolution, False)
        return {
            "voxels": torch.from_numpy(grid[None, :3].copy()),
            "proprio": torch.as_tensor(prop, dtype=torch.float32)[None],
        }, ctx

    def act(self, obs, generator):
        dev = next(self.policy.parameters()).device
        a = self.policy.plan(obs["voxels"].to(dev), obs["proprio"].to(dev), generator=generator)
        return a[0].cpu().numpy(), None


def run_episode(
    env, agent, seed: int, max_steps: int, recorder: RolloutRecorder | None = None, episode: int = 0
) -> dict[str, Any]:
    """One closed-loop episode from episode seed ``seed`` (env re-seeded and reset). Returns ``success``,
    ``steps``, ``plans``, timing, and ``stage_max``: the episode maximum of each value of the environment's
    ``staged_rewards()`` after every step (robosuite's shaped-reward stages; None where the env has none)."""
    from .envs import seed_env

    seed_env(env, seed)
    g = torch.Generator().manual_seed(int(seed))
    steps, plans, success = 0, 0, False
    t_obs = t_plan = t_env = 0.0
    staged = getattr(env, "staged_rewards", None)
    stage_max: list[float] | None = None
    while steps < max_steps and not success:
        t0 = time.perf_counter()
        obs, ctx = agent.observe(env)
        t1 = time.perf_counter()
        actions, plan = agent.act(obs, g)
        t2 = time.perf_counter()
        t_obs, t_plan = t_obs + t1 - t0, t_plan + t2 - t1
        if recorder is not None:
            recorder.log_executed(steps, episode, ctx)
            if plan is not None and agent.rep is not None:
                # a policy without a background stream (z_bg constant in its training frames) plans none:
                # its plan is decoded with the observed z_bg
                h = plan.particles.shape[1]
                plan_bg = plan.bg[0] if plan.bg is not None else obs["bg"][0].expand(h, -1)
                recorder.log_plan(steps, agent.rep, plan.particles[0], plan_bg, ctx, agent.n_exe)
        plans += 1
        for a in actions[: agent.n_exe]:
            t3 = time.perf_counter()
            env.step(np.clip(a, -1.0, 1.0))
            t_env += time.perf_counter() - t3
            steps += 1
            if staged is not None:
                now = [float(v) for v in staged()]
                stage_max = (
                    now if stage_max is None else [max(a, b) for a, b in zip(stage_max, now, strict=True)]
                )
            if env._check_success():
                success = True
                break
            if steps >= max_steps:
                break
    return {
        "success": bool(success),
        "steps": steps,
        "plans": plans,
        "seconds": {"observe": t_obs, "plan": t_plan, "env": t_env},
        "stage_max": stage_max,
    }


@dataclass
class SeedResult:
    seed: int
    successes: list[bool]
    steps: list[int]
    seconds: float
    episodes: list[dict[str, Any]] = field(default_factory=list)
    #: the rollout index ``i`` of each entry (episode seed ``seed·10000 + i``); empty = 0, 1, 2, ...
    indices: list[int] = field(default_factory=list)

    def indexed(self) -> list[tuple[int, bool]]:
        """``(rollout index, success)`` of each episode run."""
        return list(zip(self.indices or range(len(self.successes)), self.successes))

    @property
    def rate_pct(self) -> float:
        return 100.0 * float(np.mean(self.successes)) if self.successes else float("nan")


def evaluate_seeds(
    env,
    agent,
    cfg: RolloutConfig,
    *,
    recorder=None,
    progress: bool = True,
    on_seed_done: Callable[[SeedResult], None] | None = None,
    skip_seeds: Sequence[int] = (),
    record_all: bool = False,
    episodes: dict[int, Sequence[int]] | None = None,
) -> list[SeedResult]:
    """Runs ``cfg.n_rollouts`` episodes for every seed of ``cfg.seeds`` in ``env`` (re-seeded and soft-reset
    per episode; the caller owns and closes it).

    ``on_seed_done`` is called after each seed (the protocol writes that seed's result file there, so a killed
    run resumes at the next seed); seeds in ``skip_seeds`` are not run. The recorder (if any) records the
    first episode of the first seed run, or every episode with ``record_all``. ``episodes``: only these
    rollout indices per seed (a seed missing from it is not run), e.g. to rerun chosen episodes exactly.
    """
    tune_malloc()  # each step's live encode reuses freed host blocks (measured 58–64 vs 88–101 ms per encode)
    results = []
    for s in cfg.seeds:
        if s in skip_seeds:
            continue
        t0 = time.time()
        if episodes is not None and s not in episodes:
            continue
        res = SeedResult(s, [], [], 0.0)
        todo = list(episodes[s]) if episodes is not None else range(cfg.n_rollouts)
        bar = tqdm(todo, desc=f"rollouts seed {s}", disable=not progress, dynamic_ncols=True)
        for i in bar:
            if recorder is not None:
                recorder.seed = s
            ep = run_episode(
                env,
                agent,
                episode_seed(s, i),
                cfg.max_steps,
                recorder if (record_all or (i == 0 and not results)) else None,
                episode=i,
            )
            res.successes.append(ep["success"])
            res.indices.append(int(i))
            res.steps.append(ep["steps"])
            res.episodes.append(ep)
            bar.set_postfix(success=f"{res.rate_pct:.0f}%")
        res.seconds = time.time() - t0
        results.append(res)
        if on_seed_done is not None:
            on_seed_done(res)
    return results
