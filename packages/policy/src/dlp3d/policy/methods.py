"""The policy methods (the rows of the policy tables), declared once.

Every consumer — the token datasets, the rollout agents, the ``dlp3d-eval policy`` protocol, its CLI help and
the leaderboard labels — reads this registry instead of keeping its own list. A method says where its
observation tokens come from (``tokens``):

- ``"particles"``: a frozen particle representation (``representation``, a model registry name, trained on the
  registered frames dataset ``dataset``) encodes the cameras' frames; EC-Diffuser plans on its particles;
- ``"state"``: tokens read from the simulator state (:mod:`dlp3d.policy.oracle`; no cameras, no frames, no
  representation) — an upper bound that separates a weak learner from a weak representation; EC-Diffuser;
- ``"voxels"``: no tokens; a voxel policy (EquiDiff) reads the fused RGB grid itself.

A method also names its ``policy``: the registered policy family (:mod:`dlp3d.core.policies`) trained on
those observations (``ec-diffuser`` on tokens, ``equidiff`` on voxels).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "PolicyMethod",
    "POLICY_METHODS",
    "get_method",
    "method_names",
    "TOKEN_KINDS",
]

TOKEN_KINDS = ("particles", "state", "voxels")


@dataclass(frozen=True)
class PolicyMethod:
    """One policy method.

    Attributes:
        name: the CLI / result-file name (``3d-dlp``, ``oracle``, ...).
        label: the leaderboard's method name: the paper's name for methods in the paper, otherwise a name
            that says it is ours and not in the paper.
        tokens: one of :data:`TOKEN_KINDS` (see the module docstring).
        policy: the registered policy family (:func:`dlp3d.core.policies.get_policy_class`) it trains.
        summary: one line for the CLI help.
        representation: model registry name of the frozen representation (``tokens == "particles"``).
        dataset: registered frames dataset the representation is trained on.
        camera: the frames dataset's ``camera`` option for image representations (``agentview``: single
            view; ``each``: one model over every camera's images); "" for voxel representations.
        views: which cameras the representation encodes: ``"first"`` (agentview / RLBench front) or ``"all"``.
        suites: the suites the method runs in by default.
        in_paper: the paper reports this method (its ``label`` is then a paper method name).
    """

    name: str
    label: str
    tokens: str
    summary: str
    policy: str = "ec-diffuser"
    representation: str = ""
    dataset: str = ""
    camera: str = ""
    views: str = "all"
    suites: tuple[str, ...] = ("mimicgen12",)
    in_paper: bool = True

    def __post_init__(self) -> None:
        if self.tokens not in TOKEN_KINDS:
            raise ValueError(f"PolicyMethod {self.name}: tokens {self.tokens!r} not in {TOKEN_KINDS}")
        if (self.tokens == "particles") != bool(self.representation):
            raise ValueError(f"PolicyMethod {self.name}: a representation exactly for particle tokens")

    @property
    def uses_cameras(self) -> bool:
        """Whether its rollouts (and data) need rendered camera frames."""
        return self.tokens != "state"


POLICY_METHODS: dict[str, PolicyMethod] = {
    m.name: m
    for m in (
        PolicyMethod(
            "3d-dlp",
            "3D-DLP",
            "particles",
            "3D-DLP-VC tokens of the fused RGB voxel grid (both cameras)",
            representation="3d-dlp-vc",
            dataset="mimicgen",
            suites=("mimicgen12", "rlbench10"),
        ),
        PolicyMethod(
            "2d-dlp",
            "2D-DLP single-view",
            "particles",
            "2D-DLP tokens of agentview",
            representation="2d-dlp",
            dataset="mimicgen-rgbd",
            camera="agentview",
            views="first",
            suites=("mimicgen12", "rlbench10"),
        ),
        PolicyMethod(
            "2d-dlp-mv",
            "2D-DLP multi-view",
            "particles",
            "2D-DLP tokens of both cameras, concatenated",
            representation="2d-dlp",
            dataset="mimicgen-rgbd",
            camera="each",
            suites=("mimicgen12", "rlbench10"),
        ),
        PolicyMethod(
            "equidiff",
            "EquiDiff (voxel only)",
            "voxels",
            "C4-equivariant diffusion policy on the RGB voxel grid",
            policy="equidiff",
        ),
        PolicyMethod(
            "oracle",
            "Oracle state tokens (dlp3d, not in the paper)",
            "state",
            "simulator-state tokens per object (position, cos/sin of k x yaw, one-hot id)",
            in_paper=False,
        ),
    )
}


def get_method(name: str) -> PolicyMethod:
    """The method ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return POLICY_METHODS[name]
    except KeyError:
        raise KeyError(f"unknown policy method {name!r}; choose one of {list(POLICY_METHODS)}") from None


def method_names(tokens: str | None = None, suite: str | None = None) -> tuple[str, ...]:
    """Method names in registry order, optionally only those with ``tokens`` / run by default in ``suite``."""
    return tuple(
        n
        for n, m in POLICY_METHODS.items()
        if (tokens is None or m.tokens == tokens) and (suite is None or suite in m.suites)
    )
