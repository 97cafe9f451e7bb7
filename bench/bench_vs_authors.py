"""Paired training-step comparison with the authors' implementation (issue 23, item 7).

    python bench/bench_vs_authors.py --authors-repo PATH [--res 64] [--batch 2] [--rounds 5] [--reps 1]
                                     [--authors-heap default|ours] [--flops]

PATH is your own checkout of the authors' repository (https://github.com/Eubooks3003/3d-dlp); it is not part
of dlp3d and nothing of it is vendored here. Without ``--authors-repo`` the script prints why it is skipped
and exits 0.

What it measures: one Adam training step (zero_grad, forward with the loss, backward, step), fp32, one
torch thread, on the same synthetic RGB voxel scene (``voxel_model_costs.scene``) for

* ours: 3D-DLP-VC at the paper configuration (``bench_train_step.make_step``: K 64, M 24, glimpse 0.25);
* theirs: ``voxel_models.DLP`` of the checkout, built from its own ``configs/voxel_rgb.json`` (``--authors-
  config``) with the keyword names its ``train_dlp_voxel.py`` passes, ``image_size`` = ``--res``, called as
  that script calls it (``model(vox, with_loss=True, beta_kl=..., beta_rec=..., kl_balance=...,
  recon_loss_type=..., recon_loss_func=calc_reconstruction_loss, beta_obj=...)``, loss
  ``out["loss_dict"]["loss"]``). Their code is imported unchanged; only modules that fail to import here
  (e.g. torchvision next to this CPU torch, wandb) are replaced by inert stubs, which the training step
  never calls.

Each model lives in its own worker process (so each gets its own glibc heap settings: ours the trainer's
``dlp3d.core.allocator`` tuning; theirs the system default unless ``--authors-heap ours``), and the parent
alternates rounds between them — ours, theirs, ours, theirs, … — so a change of machine load hits both; only
one worker computes at a time. Per round: the minimum process-CPU time of ``--reps`` steps. Reported: each
side's median over rounds, the ratio of the medians and the range of the per-round ratios. ``--flops`` also
counts one step's FLOPs on each side (``torch.utils.flop_counter``; one extra step each).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.abc
import importlib.machinery
import json
import os
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path

import common  # noqa: F401  (sys.path)

TAG = "@@BENCH "
AUTHORS_URL = "https://github.com/Eubooks3003/3d-dlp"
#: top-level modules the authors' voxel model imports that may not import here; stubbed only if they fail
STUB_CANDIDATES = ("torchvision", "wandb", "cv2", "imageio", "requests", "lpips")


# ----------------------------------------------------------------------------------------------- stubs
class _Inert:
    """Stands in for anything of a stubbed module: attributes, calls and subscripts give more of itself."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, k: str):
        if k.startswith("__"):
            raise AttributeError(k)
        return _Inert(f"{self._name}.{k}")

    def __call__(self, *a, **k):
        return _Inert(f"{self._name}()")

    def __getitem__(self, k):
        return _Inert(f"{self._name}[]")

    def __mro_entries__(self, bases):  # `class X(stubbed.Base)` still defines a class
        return (object,)


class _StubModule(types.ModuleType):
    def __getattr__(self, k: str):
        if k.startswith("__"):
            raise AttributeError(k)
        return _Inert(f"{self.__name__}.{k}")


class _StubFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Serves ``name`` and every ``name.sub`` as a stub module."""

    def __init__(self, names: set[str]):
        self.names = names

    def find_spec(self, fullname, path=None, target=None):
        if fullname.split(".")[0] in self.names:
            return importlib.machinery.ModuleSpec(fullname, self, is_package=True)
        return None

    def create_module(self, spec):
        m = _StubModule(spec.name)
        m.__path__ = []
        return m

    def exec_module(self, module):
        pass


def install_stubs(candidates=STUB_CANDIDATES) -> list[str]:
    """Stubs every candidate module whose real import fails here; returns their names."""
    failed = []
    for name in candidates:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 — ImportError, or e.g. torchvision's RuntimeError on a CPU torch
            failed.append(name)
            for k in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
                del sys.modules[k]
    if failed:
        sys.meta_path.insert(0, _StubFinder(set(failed)))
    return failed


# ----------------------------------------------------------------------------------------------- models
#: the authors' DLP keyword -> their config key, as their train_dlp_voxel.py maps them (``None``: same name)
_AUTHORS_KWARGS = {
    "cdim": "ch",
    "normalize_rgb": None,
    "n_kp_per_patch": None,
    "patch_size": None,
    "anchor_s": None,
    "n_kp_enc": None,
    "n_kp_prior": None,
    "pad_mode": None,
    "dropout": None,
    "features_dist": None,
    "learned_feature_dim": None,
    "learned_bg_feature_dim": None,
    "n_fg_categories": None,
    "n_fg_classes": None,
    "n_bg_categories": None,
    "n_bg_classes": None,
    "scale_std": None,
    "offset_std": None,
    "obj_on_alpha": None,
    "obj_on_beta": None,
    "obj_res_from_fc": None,
    "obj_ch_mult_prior": None,
    "obj_ch_mult": None,
    "obj_base_ch": None,
    "obj_final_cnn_ch": None,
    "bg_res_from_fc": None,
    "bg_ch_mult": None,
    "bg_base_ch": None,
    "bg_final_cnn_ch": None,
    "use_resblock": None,
    "num_res_blocks": None,
    "cnn_mid_blocks": None,
    "mlp_hidden_dim": None,
    "pint_enc_layers": None,
    "pint_enc_heads": None,
    "separate_depth_features": None,
    "depth_feature_dim": None,
    "split_loss": None,
    "depth_loss_ratio": None,
}


def check_authors_repo(path: str | os.PathLike) -> Path:
    """The checkout's root, or a ValueError saying what is missing."""
    p = Path(path).expanduser().resolve()
    missing = [
        f
        for f in ("voxel_models.py", "utils/loss_functions.py", "configs/voxel_rgb.json")
        if not (p / f).is_file()
    ]
    if missing:
        raise ValueError(
            f"--authors-repo {p}: not a checkout of {AUTHORS_URL} (missing {', '.join(missing)})"
        )
    return p


def authors_step(repo: Path, config: Path, res: int, batch: int):
    """(step, model, stubbed modules) of the authors' voxel DLP; see the module docstring."""
    import torch
    from voxel_model_costs import scene

    stubs = install_stubs()
    sys.path.insert(0, str(repo))
    cwd = os.getcwd()
    os.chdir(repo)  # their modules may open files relative to the checkout
    try:
        from utils.loss_functions import calc_reconstruction_loss  # type: ignore[import-not-found]
        from voxel_models import DLP  # type: ignore[import-not-found]
    finally:
        os.chdir(cwd)
    cfg = json.loads(Path(config).read_text())
    kwargs = {k: cfg[v or k] for k, v in _AUTHORS_KWARGS.items() if (v or k) in cfg}
    kwargs.update(image_size=res, timestep_horizon=1)
    torch.manual_seed(0)
    model = DLP(**kwargs).train()
    x = scene(batch, res)["x"]
    opt = torch.optim.Adam(model.parameters(), lr=cfg.get("lr", 8e-5), eps=cfg.get("adam_eps", 1e-6))
    loss_kw = dict(
        beta_kl=cfg["beta_kl"],
        beta_rec=cfg["beta_rec"],
        kl_balance=cfg["kl_balance"],
        recon_loss_type=cfg["recon_loss_type"],
        recon_loss_func=calc_reconstruction_loss,
        beta_obj=cfg.get("beta_obj", 0.0),
    )

    def step() -> None:
        opt.zero_grad()
        out = model(x, warmup=False, with_loss=True, **loss_kw)
        out["loss_dict"]["loss"].backward()
        opt.step()

    return step, model, stubs


# ----------------------------------------------------------------------------------------------- worker
def _say(**msg) -> None:
    sys.stdout.write(TAG + json.dumps(msg) + "\n")
    sys.stdout.flush()


def worker(a: argparse.Namespace) -> int:
    import torch
    from common import set_threads

    set_threads(1)  # tunes the heap unless DLP3D_MALLOC=default (the parent sets that for theirs)
    from dlp3d.core.allocator import tune_malloc

    if a.worker == "ours":
        from bench_train_step import make_step

        step, model, _ = make_step(a.res, a.batch, False)
        stubs: list[str] = []
    else:
        step, model, stubs = authors_step(Path(a.authors_repo), Path(a.authors_config), a.res, a.batch)
    step()  # warm-up (first-call allocations, lazy init)
    flops = None
    if a.flops:
        from torch.utils.flop_counter import FlopCounterMode

        with FlopCounterMode(display=False) as fc:
            step()
        flops = fc.get_total_flops()
    _say(
        ready=True,
        params=sum(p.numel() for p in model.parameters()),
        heap_tuned=tune_malloc(),
        threads=torch.get_num_threads(),
        stubs=stubs,
        flops=flops,
    )
    for line in sys.stdin:
        cmd = line.split()
        if not cmd or cmd[0] == "quit":
            break
        cpu, wall = [], []
        for _ in range(int(cmd[1])):
            t0, c0 = time.perf_counter(), time.process_time()
            step()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        _say(cpu=cpu, wall=wall)
    return 0


class _Worker:
    def __init__(self, side: str, a: argparse.Namespace, heap_default: bool):
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        if heap_default:
            env["DLP3D_MALLOC"] = "default"
        else:
            env.pop("DLP3D_MALLOC", None)
        argv = [sys.executable, __file__, "--worker", side, "--res", str(a.res), "--batch", str(a.batch)]
        argv += ["--authors-config", str(a.authors_config)]
        if a.authors_repo:
            argv += ["--authors-repo", str(a.authors_repo)]
        if a.flops:
            argv.append("--flops")
        self.side = side
        self.p = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        self.info = self._read()

    def _read(self) -> dict:
        for line in self.p.stdout:
            if line.startswith(TAG):
                return json.loads(line[len(TAG) :])
        raise RuntimeError(f"{self.side} worker exited (status {self.p.wait()}) before answering")

    def run(self, reps: int) -> dict:
        self.p.stdin.write(f"run {reps}\n")
        self.p.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.p.poll() is None:
            self.p.stdin.write("quit\n")
            self.p.stdin.flush()
            self.p.wait(timeout=60)


def compare(a: argparse.Namespace) -> dict:
    from common import print_machine, record

    print_machine()
    print(
        f"{a.res}^3 batch {a.batch}, fp32, 1 thread per worker, {a.rounds} alternating rounds x {a.reps} "
        "step(s)"
    )
    ours = _Worker("ours", a, heap_default=False)
    theirs = _Worker("authors", a, heap_default=a.authors_heap == "default")
    try:
        for w in (ours, theirs):
            i = w.info
            print(
                f"{w.side}: {i['params'] / 1e6:.1f} M parameters, heap tuned {i['heap_tuned']}, "
                f"{i['threads']} thread(s)"
                + (f", stubbed imports: {', '.join(i['stubs'])}" if i["stubs"] else "")
                + (f", {i['flops'] / 1e12:.3f} TFLOP/step" if i["flops"] else "")
            )
        o_cpu, t_cpu = [], []
        for r in range(a.rounds):
            o_cpu.append(min(ours.run(a.reps)["cpu"]))
            t_cpu.append(min(theirs.run(a.reps)["cpu"]))
            print(
                f"round {r}: ours {o_cpu[-1]:.3f} s CPU, authors {t_cpu[-1]:.2f} s CPU, "
                f"ratio {t_cpu[-1] / o_cpu[-1]:.1f}",
                flush=True,
            )
    finally:
        ours.close()
        theirs.close()
    mo, mt = statistics.median(o_cpu), statistics.median(t_cpu)
    per_round = [t / o for o, t in zip(o_cpu, t_cpu)]
    print(
        f"median of round minima: ours {mo:.3f} s, authors {mt:.2f} s per step -> {mt / mo:.1f}x "
        f"(rounds {min(per_round):.1f}-{max(per_round):.1f}); authors' heap: {a.authors_heap}"
    )
    fo, ft = ours.info.get("flops"), theirs.info.get("flops")
    if fo and ft:
        print(
            f"FLOPs per step: ours {fo:.3g}, authors {ft:.3g} ({ft / fo:.1f}x); per CPU-second: ours "
            f"{fo / mo / 1e12:.3f}, authors {ft / mt / 1e12:.3f} TFLOP/s"
        )
    return record(
        "vs_authors",
        res=a.res,
        batch=a.batch,
        rounds=a.rounds,
        reps=a.reps,
        authors_heap=a.authors_heap,
        ours_cpu_s=o_cpu,
        authors_cpu_s=t_cpu,
        ratio=mt / mo,
        ours_params=ours.info["params"],
        authors_params=theirs.info["params"],
        ours_flops=fo,
        authors_flops=ft,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--authors-repo", default=None, help=f"your checkout of {AUTHORS_URL}")
    ap.add_argument(
        "--authors-config", default=None, help="their config JSON (default: configs/voxel_rgb.json)"
    )
    ap.add_argument(
        "--authors-heap",
        choices=("default", "ours"),
        default="default",
        help="glibc heap settings of the authors' worker (default: the system's; ours: the same "
        "tuning as our trainer)",
    )
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument(
        "--reps", type=int, default=1, help="steps per round and side (the round's minimum counts)"
    )
    ap.add_argument("--flops", action="store_true", help="also count one step's FLOPs on each side")
    ap.add_argument("--worker", choices=("ours", "authors"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        return worker(a)
    if not a.authors_repo:
        print(
            "bench_vs_authors: skipped: no checkout of the authors' code given. Clone "
            f"{AUTHORS_URL} and pass --authors-repo PATH (their code is not part of dlp3d and is not "
            "vendored here)."
        )
        return 0
    try:
        repo = check_authors_repo(a.authors_repo)
    except ValueError as e:
        print(f"bench_vs_authors: {e}", file=sys.stderr)
        return 2
    a.authors_repo = repo
    a.authors_config = Path(a.authors_config) if a.authors_config else repo / "configs" / "voxel_rgb.json"
    compare(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
