"""The 12 MimicGen tasks: which simulator environment builds each one, and its fixed workspace box.

Five tasks are built here on robosuite 1.5 (four of robosuite's own environments and :class:`StackThree`,
written in robosuite's style); the other seven exist only in the ``mimicgen`` package (names ``<Task>_D0``)
and are created through it when it is importable.

Workspace boxes (AABBs, world frame, metres, (x, y, z)) are the crop-and-voxelise bounds of the fused point
cloud. The paper gives no numbers; ours put the bottom face 1 cm below the table top (so the table surface is
inside the box) and span every object's reachable region. Stack's box is the one measured in
``environment.md`` (x, y in [-0.3, 0.3], z in [0.79, 1.39]).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TaskSpec", "TASKS", "BUILT_HERE", "MIMICGEN_ONLY", "get_task", "list_tasks"]


@dataclass(frozen=True)
class TaskSpec:
    """One MimicGen task.

    Attributes:
        name: our task name (``stack``, ``square``, ...), as the CLI and the policy suite use it.
        env_name: the robosuite environment class name that builds it here (robosuite's registry name).
        mimicgen_name: MimicGen's name for the task (``<Task>_D0``), the ``env_name`` in official HDF5 files.
        source: ``"robosuite"`` (robosuite 1.5's own env), ``"dlp3d"`` (written here) or ``"mimicgen"``.
        pmin, pmax: workspace box corners (x, y, z), metres.
        table_height: world z of the table top, metres (used by the table-plane checks).
        horizon: maximum environment steps of a policy rollout (the paper's protocol uses 500).
        env_kwargs: extra keyword arguments for ``robosuite.make`` (variant choices, documented per task).
        description: one line.
        stages: names of the values the environment's own ``staged_rewards()`` returns, in order (robosuite's
            shaped-reward stages, e.g. Stack's reach + grasp / lift + align / stack); rollouts record the
            episode maximum of each as a progress measure beside success. Empty: none recorded.
    """

    name: str
    env_name: str
    mimicgen_name: str
    source: str
    pmin: tuple[float, float, float]
    pmax: tuple[float, float, float]
    table_height: float
    horizon: int = 500
    env_kwargs: tuple[tuple[str, object], ...] = ()
    description: str = ""
    stages: tuple[str, ...] = ()

    @property
    def built_here(self) -> bool:
        return self.source in ("robosuite", "dlp3d")


_TABLE_BOX = ((-0.3, -0.3, 0.79), (0.3, 0.3, 1.39))

TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in [
        TaskSpec(
            "stack",
            "Stack",
            "Stack_D0",
            "robosuite",
            *_TABLE_BOX,
            0.80,
            description="stack the red cube on the green cube",
            # robosuite Stack.staged_rewards: reach (1 - tanh(10 d)) * 0.25, + 0.25 while cube A is grasped;
            # lift 1 when cube A is 4 cm above the table, + 0.5 (1 - tanh(horizontal distance to B)); stack 2
            stages=("reach_grasp", "lift_align", "stack"),
        ),
        TaskSpec(
            "stack_three",
            "StackThree",
            "StackThree_D0",
            "dlp3d",
            *_TABLE_BOX,
            0.80,
            description="stack the red cube on the green cube, then the blue cube on the red one",
            stages=("first_stack", "second_stack"),  # StackThree.staged_rewards
        ),
        TaskSpec(
            "square",
            "NutAssemblySquare",
            "Square_D0",
            "robosuite",
            (-0.3, -0.3, 0.81),
            (0.3, 0.3, 1.41),
            0.82,
            description="put the square nut on the square peg",
            stages=("reach", "grasp", "lift", "hover"),  # robosuite NutAssembly.staged_rewards
        ),
        TaskSpec(
            "nut_assembly",
            "NutAssembly",
            "NutAssembly_D0",
            "robosuite",
            (-0.3, -0.3, 0.81),
            (0.3, 0.3, 1.41),
            0.82,
            horizon=700,
            description="put the square nut on the square peg and the round nut on the round peg",
            stages=("reach", "grasp", "lift", "hover"),
        ),
        # PickPlace variant: robosuite's PickPlaceCan (one can, from the left bin into its compartment of the
        # right bin; the robomimic "can" task) plus the sideview camera the bins arena lacks
        # (PickPlaceCanTwoView).
        # MimicGen's PickPlace_D0 moves all four objects (milk, bread, cereal, can); the single-object variant
        # keeps the same scene, bins and per-object success rule.
        TaskSpec(
            "pick_place",
            "PickPlaceCanTwoView",
            "PickPlace_D0",
            "dlp3d",
            (-0.2, -0.55, 0.79),
            (0.4, 0.55, 1.19),
            0.80,
            description="move the can from the left bin into its compartment of the right bin (PickPlaceCan)",
            stages=("reach", "grasp", "lift", "hover"),  # robosuite PickPlace.staged_rewards
        ),
        TaskSpec(
            "coffee",
            "Coffee_D0",
            "Coffee_D0",
            "mimicgen",
            *_TABLE_BOX,
            0.80,
            description="put the coffee pod into the machine and close the lid",
        ),
        TaskSpec(
            "coffee_preparation",
            "CoffeePreparation_D0",
            "CoffeePreparation_D0",
            "mimicgen",
            (-0.4, -0.4, 0.79),
            (0.4, 0.4, 1.39),
            0.80,
            horizon=800,
            description="mug onto the machine, pod from the drawer into the machine, close the lid",
        ),
        TaskSpec(
            "hammer_cleanup",
            "HammerCleanup_D0",
            "HammerCleanup_D0",
            "mimicgen",
            *_TABLE_BOX,
            0.80,
            description="open the drawer, put the hammer in, close it",
        ),
        TaskSpec(
            "mug_cleanup",
            "MugCleanup_D0",
            "MugCleanup_D0",
            "mimicgen",
            *_TABLE_BOX,
            0.80,
            description="open the drawer, put the mug in, close it",
        ),
        TaskSpec(
            "kitchen",
            "Kitchen_D0",
            "Kitchen_D0",
            "mimicgen",
            (-0.4, -0.4, 0.79),
            (0.4, 0.4, 1.39),
            0.80,
            horizon=800,
            description="stove on, pot on stove, bread in pot, pot to serving area, stove off",
        ),
        TaskSpec(
            "three_piece_assembly",
            "ThreePieceAssembly_D0",
            "ThreePieceAssembly_D0",
            "mimicgen",
            *_TABLE_BOX,
            0.80,
            description="insert two pieces into the base in order",
        ),
        TaskSpec(
            "threading",
            "Threading_D0",
            "Threading_D0",
            "mimicgen",
            *_TABLE_BOX,
            0.80,
            description="thread the needle through the tripod's hole",
        ),
    ]
}

BUILT_HERE = tuple(n for n, t in TASKS.items() if t.built_here)
MIMICGEN_ONLY = tuple(n for n, t in TASKS.items() if not t.built_here)


def list_tasks() -> list[str]:
    return list(TASKS)


def get_task(name: str) -> TaskSpec:
    """The task named ``name`` (our name, e.g. ``stack``, or MimicGen's, e.g. ``Stack_D0``)."""
    if name in TASKS:
        return TASKS[name]
    for t in TASKS.values():
        if name in (t.mimicgen_name, t.env_name):
            return t
    raise KeyError(f"unknown task {name!r}; the 12 MimicGen tasks are: {', '.join(TASKS)}")
