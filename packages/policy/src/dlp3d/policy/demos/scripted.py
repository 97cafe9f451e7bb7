"""Scripted demonstrators: closed-loop pick-and-place waypoint controllers for the tasks built here.

Every demonstrator reads the simulator's ground-truth object poses (never the cameras) and emits robosuite 1.5
OSC_POSE delta actions ``[dx, dy, dz, drx, dry, drz, gripper]`` in [-1, 1] (0.05 m and 0.5 rad per unit, base
frame = world orientation for the table-mounted Panda; gripper -1 open, +1 close).

One *pick-and-place* is a fixed sequence of phases — hover over the grasp point with the gripper yawed to the
object, descend, close, lift, carry over the goal, descend, open, retreat — each tracked in closed loop: while
carrying, the end-effector target is ``eef + (goal - object)`` recomputed every step, so the object (not the
hand) is steered onto the goal and grasp offsets or slip are corrected. Multi-object tasks chain several
pick-and-places. The episode ends at the env's success check (then a few settle steps) or at the step limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..envs.capture import quat_xyzw_to_matrix

__all__ = ["PickPlaceStep", "ScriptedPolicy", "make_scripted_policy", "SCRIPTED_TASKS", "yaw_of"]

POS_SCALE = 0.05  # metres per unit action
# hand yaw offsets from the start yaw that keep the Panda's wrist (joint 7, range +-2.9 rad, 0.8 rad at the
# start; yaw grows as joint 7 decreases) inside its range with a margin. The lower end is tighter than joint 7
# alone suggests: reaching to the left (+y) turns joints 1/5 too, and at offset -1.5 joint 7 is already on its
# +2.9 limit, so the hand misses the commanded yaw and lands 2-3 cm off a nut's handle
WRIST_YAW_RANGE = (-1.2, 3.4)
ROT_SCALE = 0.5  # radians per unit action
# cost per radian of the hand's yaw offset from the start yaw at the placement (objects turned while
# carried): the handle grasp is symmetric under a half turn, but the arm is not: over NutAssembly's pegs
# (x = 0.23 m, near the Panda's reach) a hand turned by ~pi from its start yaw drives the elbow (joint 4) onto
# its limit, where OSC can no longer pull the hand back (carry overshoots the peg, the way home stalls); a
# final offset near 0 keeps the elbow bent
FINAL_YAW_WEIGHT = 1.0
MAX_TURN = 1.25 * np.pi  # largest planned turn of a carried object (rad)
TURN_BEFORE_CARRY = 0.25  # rad: a carried object is turned to within this of its final yaw, then carried


def _wrap(a: np.ndarray | float, period: float) -> float:
    """Wraps an angle to [-period / 2, period / 2)."""
    return float((a + period / 2) % period - period / 2)


def yaw_of(R: np.ndarray) -> float:
    """Yaw (rotation about world z) of a rotation matrix's x axis."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of rotation matrix ``R``."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    ang = np.arccos(c)
    if ang < 1e-6:
        return np.zeros(3)
    if np.pi - ang < 1e-4:  # near 180 degrees
        w, v = np.linalg.eigh((R + R.T) / 2)
        axis = v[:, np.argmax(w)]
        return axis * ang
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(ang))
    return axis * ang


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass
class PickPlaceStep:
    """One pick-and-place.

    Attributes:
        obj: callable ``env -> (position [3], rotation [3, 3])`` of the object's reference point.
        grasp: callable ``env -> position [3]`` where the fingers close (object frame point, world coords).
        grasp_yaw: callable ``env -> yaw`` (rad) the gripper should have at the grasp.
        yaw_period: symmetry period of the grasp yaw (pi/2 for cubes, pi for a handle, 2 pi for none).
        goal: callable ``env -> position [3]`` where the object's reference point must end up.
        rotations: optional callable ``env -> [(final object yaw, cost), ...]``: the yaws the object may be
            turned to while carrying (e.g. a nut aligned with its peg, handle towards the robot) and how much
            each is preferred (lower is better); None keeps the object's yaw.
        release_height: the object reference point is released this far above ``goal``'s z.
        descend_offset: hover height above the grasp / goal.
        done: callable ``env -> bool``: this step's sub-goal is achieved (skip it if already true).
        grasp_depth: the hand aims this far below the grasp point while descending.
        place_tol: horizontal object-to-goal distance (m) at which carrying ends and lowering starts.
    """

    obj: object
    grasp: object
    grasp_yaw: object
    yaw_period: float
    goal: object
    rotations: object = None
    release_height: float = 0.01
    descend_offset: float = 0.10
    done: object = None
    grasp_depth: float = 0.0
    place_tol: float = 0.006


@dataclass
class ScriptedPolicy:
    """Closed-loop phase machine over a list of :class:`PickPlaceStep` (see the module docstring).

    Call :meth:`reset` after ``env.reset()`` and :meth:`act` once per ``env.step``.
    """

    steps: list[PickPlaceStep]
    lift_height: float = 0.12  # carry height of the object above the goal's z
    pos_tol: float = 0.006
    close_steps: int = 12
    open_steps: int = 10
    max_phase_steps: int = 120
    max_regrasps: int = 2  # re-grasps per pick after a missed grasp (the object did not rise with the hand)
    seed: int = 0
    noise: float = 0.0  # std of the Gaussian noise perturb() adds to executed actions; 0: deterministic
    _i: int = 0
    _hist: list = field(default_factory=list)
    _hover_z: float = 0.0
    _home: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _phase: str = "hover"
    _t: int = 0
    _down: np.ndarray = field(default_factory=lambda: np.eye(3))
    _rng: np.random.Generator | None = None
    _grasp_off: float = 0.0
    _retries: int = 0
    _lift_start: tuple = (0.0, 0.0)
    _hold_off: float = 0.0
    _phi: float | None = None
    _final_off: float = 0.0
    _unw: float = 0.0
    _yaw_last: float = 0.0

    def reset(self, env) -> None:
        self._i, self._phase, self._t, self._retries = 0, "hover", 0, 0
        R = _eef_R(env)
        self._down = _rz(-yaw_of(R)) @ R  # the start orientation with its yaw removed (gripper pointing down)
        self._rng = np.random.default_rng(self.seed)
        self._yaw_cmd = self._yaw_home = yaw_of(R)
        self._home = _eef_pos(env)
        self._yaw_last, self._unw = self._yaw_home, 0.0

    def _plan_yaw(self, env, st: PickPlaceStep) -> None:
        """Chooses the grasp yaw (among the grasp's symmetric equivalents) and the object's final yaw so that
        the wrist stays inside its range: hand yaw offsets from the start yaw must stay in
        ``WRIST_YAW_RANGE`` at the grasp and after the carry rotation."""
        lo, hi = WRIST_YAW_RANGE
        base = st.grasp_yaw(env) - self._yaw_home
        psi = yaw_of(st.obj(env)[1])
        rots = [(None, 0.0)] if st.rotations is None else st.rotations(env)
        best = None
        n = int(round(2 * np.pi / st.yaw_period))
        for k in range(-2 * n, 2 * n + 1):
            o = base + k * st.yaw_period
            if not lo <= o <= hi:
                continue
            for phi, cost in rots:
                if phi is None:
                    turns = [0.0]
                else:  # the short way round, or the long way (up to MAX_TURN) when that suits the wrist
                    d = _wrap(phi - psi, 2 * np.pi)
                    turns = [t for t in (d, d - 2 * np.pi, d + 2 * np.pi) if abs(t) <= MAX_TURN]
                for delta in turns:
                    if not lo <= o + delta <= hi:
                        continue
                    score = cost + 0.3 * abs(delta) + 0.1 * abs(o)
                    if phi is not None:
                        score += FINAL_YAW_WEIGHT * abs(o + delta)
                    if best is None or score < best[0]:
                        best = (score, o, phi, o + delta)
        if best is None:  # nothing fits: nearest grasp, keep the object's yaw
            o = _wrap(base, st.yaw_period)
            best = (0.0, o, None, o)
        _, self._grasp_off, self._phi, self._final_off = best

    def _yaw_step(self, target_off: float, max_step: float = 0.5) -> float:
        """Absolute yaw command moving the hand towards offset ``target_off`` (from the start yaw) along the
        unwrapped path, at most ``max_step`` rad per step (so the shortest-rotation controller turns the
        intended way)."""
        return self._yaw_last + float(np.clip(target_off - self._unw, -max_step, max_step))

    @property
    def finished(self) -> bool:
        return self._i >= len(self.steps)

    def _next_phase(self, name: str) -> None:
        if name == "hover" and self._phase in ("home", "retreat", "done"):
            self._retries = 0  # a new pick-and-place
        self._phase, self._t = name, 0
        self._hist = []

    def _stalled(self, eef: np.ndarray, window: int = 8, eps: float = 0.001) -> bool:
        """The hand moved less than ``eps`` over the last ``window`` steps (blocked by contact or reach)."""
        self._hist.append(eef.copy())
        if len(self._hist) <= window:
            return False
        return bool(np.linalg.norm(self._hist[-1] - self._hist[-1 - window]) < eps)

    def act(self, env) -> np.ndarray:
        eef = _eef_pos(env)
        R = _eef_R(env)
        yaw_now = yaw_of(R)
        self._unw += _wrap(yaw_now - self._yaw_last, 2 * np.pi)
        self._yaw_last = yaw_now
        grip = -1.0
        if self.finished:
            return self._command(eef, eef + np.array([0, 0, 0.02]), R, yaw_now, -1.0)
        st = self.steps[self._i]
        if self._phase == "hover" and st.done is not None and st.done(env):
            self._i += 1
            return self.act(env) if not self.finished else self._command(eef, eef, R, yaw_now, -1.0)
        self._t += 1
        p_obj, p_rot = st.obj(env)
        if self._phase in ("hover", "descend", "close"):
            g = st.grasp(env)
            if self._phase == "hover" and self._t == 1:
                self._plan_yaw(env, st)
            # the planned grasp branch, following the object's current yaw
            off = st.grasp_yaw(env) - self._yaw_home
            off = self._grasp_off + _wrap(off - self._grasp_off, st.yaw_period)
            yaw_t = self._yaw_step(off)
            self._yaw_cmd = yaw_t
            self._hold_off = off
            if self._phase == "hover":
                target = g + np.array([0, 0, st.descend_offset])
                xy_err = np.linalg.norm((target - eef)[:2])
                if (xy_err < 0.01 and abs(target[2] - eef[2]) < 0.02 and abs(off - self._unw) < 0.05) or (
                    self._t > self.max_phase_steps
                ):
                    self._next_phase("descend")
                # approach from above: keep the height the hand had when this phase began (if higher) until
                # it is above the object (a fixed height: re-reading the hand's height would ratchet upwards)
                if self._t == 1:
                    self._hover_z = max(target[2], eef[2])
                if xy_err > 0.03:
                    target[2] = self._hover_z
                return self._command(eef, target, R, yaw_t, -1.0)
            if self._phase == "descend":
                target = g - np.array([0, 0, st.grasp_depth])
                stalled = self._stalled(eef) and np.linalg.norm((target - eef)[:2]) < 0.01
                if np.linalg.norm(target - eef) < self.pos_tol or stalled or self._t > self.max_phase_steps:
                    self._next_phase("close")
                return self._command(eef, target, R, yaw_t, -1.0)
            # close
            if self._t >= self.close_steps:
                self._next_phase("lift")
            return self._command(eef, eef, R, self._yaw_step(self._hold_off), 1.0)
        grip = 1.0
        goal = st.goal(env)
        if self._phase in ("lift", "carry", "lower"):
            yaw_err = 0.0
            if self._phi is not None and self._phase != "lift":
                # turn the object to its planned yaw once it is up (the way planned), slowly: a fast turn
                # swings the object about the grasp and drags the hand off its position target
                yaw_err = _wrap(self._phi - yaw_of(p_rot), 2 * np.pi)
                # the hand offset that gives the object yaw phi, on the planned branch (which may be the long
                # way round): the nearest one to the planned final offset
                target = self._final_off + _wrap(self._unw + yaw_err - self._final_off, 2 * np.pi)
                yaw_t = self._yaw_step(target, 0.12)
            else:
                yaw_t = self._yaw_step(self._hold_off)
            if self._phase == "lift":
                if self._t == 1:
                    self._lift_start = (float(eef[2]), float(p_obj[2]))
                if eef[2] - self._lift_start[0] > 0.05 and p_obj[2] - self._lift_start[1] < 0.01:
                    if self._retries < self.max_regrasps:  # the hand rose without the object: grasp again
                        self._retries += 1
                        self._next_phase("hover")
                        return self._command(eef, eef, R, yaw_t, -1.0)
                z_carry = goal[2] + self.lift_height
                target = eef + np.array([0, 0, z_carry - p_obj[2]])
                target[:2] = eef[:2]
                if p_obj[2] > z_carry - 0.02 or self._t > self.max_phase_steps:
                    self._next_phase("carry")
                return self._command(eef, target, R, yaw_t, grip)
            if self._phase == "carry":
                z_carry = goal[2] + self.lift_height
                obj_target = np.array([goal[0], goal[1], z_carry])
                target = eef + (obj_target - p_obj)
                if abs(yaw_err) > TURN_BEFORE_CARRY:
                    # turn the object where it was lifted (near the robot, mid-workspace) before carrying it:
                    # turning on the way moves the grasp point around the object, and near the reach limit
                    # the hand overshoots onto the elbow's joint limit while it follows
                    target[:2] = eef[:2]
                ok_yaw = abs(yaw_err) < 0.05
                near = np.linalg.norm((obj_target - p_obj)[:2]) < st.place_tol
                if (near and ok_yaw) or self._t > self.max_phase_steps:
                    self._next_phase("lower")
                return self._command(eef, target, R, yaw_t, grip)
            # lower
            obj_target = goal + np.array([0, 0, st.release_height])
            target = eef + (obj_target - p_obj)
            arrived = np.linalg.norm(obj_target - p_obj) < 0.006 or self._stalled(eef)
            if arrived or self._t > self.max_phase_steps:
                self._next_phase("release")
            return self._command(eef, target, R, yaw_t, grip)
        if self._phase == "release":
            if self._t >= self.open_steps:
                self._next_phase("retreat")
            return self._command(eef, eef, R, yaw_now, -1.0)
        if self._phase == "retreat":  # straight up, out of the placed object
            target = eef.copy()
            target[2] = goal[2] + self.lift_height
            if eef[2] > target[2] - 0.03 or self._t > 40:
                self._next_phase("home" if self._i + 1 < len(self.steps) else "done")
                if self._phase == "done":
                    self._i += 1
            return self._command(eef, target, R, yaw_now, -1.0)
        # home: back to the start pose between pick-and-places (far placements stretch the arm; from there
        # the next approach would run into the elbow's joint limit)
        if (np.linalg.norm(self._home - eef) < 0.03 and abs(self._unw) < 0.1) or self._t > 80:
            self._i += 1
            self._next_phase("hover")
        return self._command(eef, self._home, R, self._yaw_step(0.0), -1.0)

    def _command(self, eef, target, R, yaw_t, grip) -> np.ndarray:
        a = np.zeros(7)
        a[:3] = np.clip((target - eef) / POS_SCALE, -1, 1)
        R_des = _rz(yaw_t) @ self._down
        a[3:6] = np.clip(_rotvec(R_des @ R.T) / ROT_SCALE, -1, 1)
        a[6] = grip
        return a

    def perturb(self, a: np.ndarray) -> np.ndarray:
        """The action to execute for the clean action ``a``: ``a`` plus Gaussian noise of std ``noise`` on the
        arm dimensions (clipped to [-1, 1]), drawn from this policy's seeded generator; ``a`` itself when
        ``noise == 0``. Executing the perturbed action while recording the clean one as the label is DART
        (the demonstrator's correction from the states that noise leads to)."""
        if self.noise <= 0:
            return a
        out = np.array(a, dtype=np.float64)
        out[:6] = np.clip(out[:6] + self._rng.normal(0, self.noise, 6), -1, 1)
        return out


# ---------------------------------------------------------------------------------------------- env probes
def _eef_site(env) -> int:
    sid = env.robots[0].eef_site_id
    return sid["right"] if isinstance(sid, dict) else sid


def _eef_pos(env) -> np.ndarray:
    return np.array(env.sim.data.site_xpos[_eef_site(env)])


def _eef_R(env) -> np.ndarray:
    return np.array(env.sim.data.site_xmat[_eef_site(env)]).reshape(3, 3)


def _body(env, name: str):
    bid = env.sim.model.body_name2id(name)
    q = np.array(env.sim.data.body_xquat[bid])  # wxyz
    return np.array(env.sim.data.body_xpos[bid]), quat_xyzw_to_matrix(np.r_[q[1:], q[0]])


def _site(env, name: str) -> np.ndarray:
    return np.array(env.sim.data.site_xpos[env.sim.model.site_name2id(name)])


def _cube_step(env, top: str, bottom: str, top_half: float, bottom_half: float, done) -> PickPlaceStep:
    def obj(e, _n=top):
        return _body(e, f"{_n}_main")

    return PickPlaceStep(
        obj=obj,
        grasp=lambda e: obj(e)[0],
        grasp_yaw=lambda e: yaw_of(obj(e)[1]),
        yaw_period=np.pi / 2,
        goal=lambda e: _body(e, f"{bottom}_main")[0] + np.array([0, 0, bottom_half + top_half]),
        release_height=0.008,
        done=done,
        grasp_depth=0.005,
    )


def _stack(env, seed: int, noise: float) -> ScriptedPolicy:
    return ScriptedPolicy([_cube_step(env, "cubeA", "cubeB", 0.02, 0.025, None)], seed=seed, noise=noise)


def _stack_three(env, seed: int, noise: float) -> ScriptedPolicy:
    return ScriptedPolicy(
        [
            _cube_step(env, "cubeA", "cubeB", 0.02, 0.025, lambda e: e._stacked(e.cubeA, e.cubeB)),
            _cube_step(env, "cubeC", "cubeA", 0.02, 0.02, None),
        ],
        seed=seed,
        noise=noise,
    )


def _nut_step(env, nut_index: int, handle_towards_robot: bool) -> PickPlaceStep:
    """Pick a nut by its handle and drop it over its peg.

    ``handle_towards_robot``: turn the nut while carrying so its handle points at the robot (yaw pi), which
    keeps the hand well inside the arm's reach over the peg (needed before a second pick in NutAssembly);
    otherwise the square nut is only turned to the nearest peg-aligned yaw (the smallest turn) and the round
    nut is not turned.
    """
    nut = env.nuts[nut_index]
    peg = "peg1" if nut_index == 0 else "peg2"
    square = "square" in nut.name.lower()

    def obj(e):
        return _body(e, nut.root_body)

    def handle(e):
        return _site(e, nut.important_sites["handle"])

    def goal(e):
        p = np.array(e.sim.data.body_xpos[e.sim.model.body_name2id(peg)])
        return np.array([p[0], p[1], e.table_offset[2] + 0.02])  # nut centre rests 2 cm above the table

    def rotations(e):
        """Final nut yaws: aligned with the peg (square: a multiple of 90 degrees), preferring the handle
        (nut +x) towards the robot (yaw pi): the hand then stays well inside the arm's reach over the peg."""
        if not square:
            return [(np.pi, 0.0)]
        w = 2.0 if handle_towards_robot else 0.0
        return [(k * np.pi / 2, w * np.cos(k * np.pi / 2)) for k in range(4)]

    return PickPlaceStep(
        obj=obj,
        grasp=handle,
        grasp_yaw=lambda e: yaw_of(obj(e)[1]) + np.pi / 2,
        yaw_period=np.pi,
        goal=goal,
        rotations=rotations if (square or handle_towards_robot) else None,
        release_height=0.06,
        done=lambda e, _i=nut_index: bool(e.on_peg(obj(e)[0], _i)),
        grasp_depth=0.0,
    )


def _square(env, seed: int, noise: float) -> ScriptedPolicy:
    return ScriptedPolicy([_nut_step(env, env.nut_id, False)], seed=seed, noise=noise, lift_height=0.15)


def _nut_assembly(env, seed: int, noise: float) -> ScriptedPolicy:
    steps = [_nut_step(env, 0, True), _nut_step(env, 1, True)]
    return ScriptedPolicy(steps, seed=seed, noise=noise, lift_height=0.15)


def _bin_goal(env, obj_i: int) -> np.ndarray:
    """Drop point in the object's compartment of the goal bin: the compartment centre moved 0.04 m towards
    the robot in x and y (the far corner is at the Panda's reach limit; success needs only the compartment).
    """
    p = np.array(env.target_bin_placements[obj_i], dtype=np.float64)
    p[0] -= 0.04
    p[1] -= 0.04 * np.sign(p[1])
    return p + np.array([0, 0, 0.05])


def _pick_place(env, seed: int, noise: float) -> ScriptedPolicy:
    obj_i = env.object_id
    obj = env.objects[obj_i]

    def pose(e):
        return _body(e, obj.root_body)

    return ScriptedPolicy(
        [
            PickPlaceStep(
                obj=pose,
                grasp=lambda e: pose(e)[0],
                grasp_yaw=lambda e: 0.0,
                yaw_period=np.pi / 2,
                goal=lambda e: _bin_goal(e, obj_i),
                release_height=0.03,
                place_tol=0.02,
            )
        ],
        seed=seed,
        noise=noise,
        lift_height=0.15,
    )


SCRIPTED_TASKS = {
    "stack": _stack,
    "stack_three": _stack_three,
    "square": _square,
    "nut_assembly": _nut_assembly,
    "pick_place": _pick_place,
}


def make_scripted_policy(task: str, env, seed: int = 0, noise: float = 0.0) -> ScriptedPolicy:
    """The scripted demonstrator of ``task`` for ``env`` (call ``.reset(env)`` after each env reset)."""
    if task not in SCRIPTED_TASKS:
        raise KeyError(
            f"no scripted demonstrator for task {task!r} (scripted: {', '.join(SCRIPTED_TASKS)}); the "
            "MimicGen-only tasks use the official MimicGen datasets (dlp3d-eval data frames --hdf5 FILE)"
        )
    return SCRIPTED_TASKS[task](env, seed, noise)
