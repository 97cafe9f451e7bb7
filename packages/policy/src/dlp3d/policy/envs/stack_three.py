"""``StackThree``: stack three cubes into one tower, in robosuite's environment style (robosuite 1.5).

The scene is robosuite's Stack table with a third cube: red ``cubeA`` (4 cm), green ``cubeB`` (5 cm, the base)
and blue ``cubeC`` (4 cm), placed uniformly at random (random yaw) in a 0.2 m x 0.2 m square on the table. The
task (MimicGen's *Stack Three*) is to put cubeA on cubeB and then cubeC on cubeA. Success: cubeA touches
cubeB
and is above it, cubeC touches cubeA and is above it, and the gripper holds neither cube.

Defining the class registers it in robosuite's environment registry (robosuite's ``EnvMeta`` metaclass), so
``robosuite.make("StackThree", ...)`` works once this module is imported.
"""

from __future__ import annotations

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import UniformRandomSampler
from robosuite.utils.transform_utils import convert_quat

__all__ = ["StackThree"]

_CUBES = (  # name, half size, rgba, texture
    ("cubeA", 0.02, (1, 0, 0, 1), "WoodRed"),
    ("cubeB", 0.025, (0, 1, 0, 1), "WoodGreen"),
    ("cubeC", 0.02, (0, 0, 1, 1), "WoodBlue"),
)


class StackThree(ManipulationEnv):
    """Three-cube stacking for one single-arm robot. Arguments are those of robosuite's ``Stack``."""

    def __init__(
        self,
        robots,
        env_configuration="default",
        controller_configs=None,
        gripper_types="default",
        base_types="default",
        initialization_noise="default",
        table_full_size=(0.8, 0.8, 0.05),
        table_friction=(1.0, 5e-3, 1e-4),
        use_camera_obs=True,
        use_object_obs=True,
        reward_scale=1.0,
        reward_shaping=False,
        placement_initializer=None,
        has_renderer=False,
        has_offscreen_renderer=True,
        render_camera="frontview",
        render_collision_mesh=False,
        render_visual_mesh=True,
        render_gpu_device_id=-1,
        control_freq=20,
        lite_physics=True,
        horizon=1000,
        ignore_done=False,
        hard_reset=True,
        camera_names="agentview",
        camera_heights=256,
        camera_widths=256,
        camera_depths=False,
        camera_segmentations=None,
        renderer="mjviewer",
        renderer_config=None,
        seed=None,
    ):
        self.table_full_size = table_full_size
        self.table_friction = table_friction
        self.table_offset = np.array((0, 0, 0.8))
        self.reward_scale = reward_scale
        self.reward_shaping = reward_shaping
        self.use_object_obs = use_object_obs
        self.placement_initializer = placement_initializer
        super().__init__(
            robots=robots,
            env_configuration=env_configuration,
            controller_configs=controller_configs,
            base_types=base_types,
            gripper_types=gripper_types,
            initialization_noise=initialization_noise,
            use_camera_obs=use_camera_obs,
            has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer,
            render_camera=render_camera,
            render_collision_mesh=render_collision_mesh,
            render_visual_mesh=render_visual_mesh,
            render_gpu_device_id=render_gpu_device_id,
            control_freq=control_freq,
            lite_physics=lite_physics,
            horizon=horizon,
            ignore_done=ignore_done,
            hard_reset=hard_reset,
            camera_names=camera_names,
            camera_heights=camera_heights,
            camera_widths=camera_widths,
            camera_depths=camera_depths,
            camera_segmentations=camera_segmentations,
            renderer=renderer,
            renderer_config=renderer_config,
            seed=seed,
        )

    # ----------------------------------------------------------------------------------------------- reward
    def reward(self, action=None):
        """Sparse: 1 when both stacks are made (times ``reward_scale``). Shaped: best stage, in [0, 1]."""
        if self.reward_shaping:
            r = max(self.staged_rewards()) / 2.0
        else:
            r = 1.0 if self._check_success() else 0.0
        return r * self.reward_scale if self.reward_scale is not None else r

    def _stacked(self, top, bottom) -> bool:
        top_pos = self.sim.data.body_xpos[self.cube_body_ids[top.name]]
        bot_pos = self.sim.data.body_xpos[self.cube_body_ids[bottom.name]]
        grasped = self._check_grasp(gripper=self.robots[0].gripper, object_geoms=top)
        return bool(not grasped and top_pos[2] > bot_pos[2] + 0.02 and self.check_contact(top, bottom))

    def staged_rewards(self):
        """(first stack made: 1 else reaching/lifting progress in [0, 1), second stack: 2 if made else 0)."""
        cubeA_pos = self.sim.data.body_xpos[self.cube_body_ids["cubeA"]]
        eef = self.sim.data.site_xpos[self.robots[0].eef_site_id["right"]]
        if self._stacked(self.cubeA, self.cubeB):
            first = 1.0
        else:
            first = 0.5 * (1 - np.tanh(10.0 * np.linalg.norm(eef - cubeA_pos)))
            if cubeA_pos[2] > self.table_offset[2] + 0.04:
                first = 0.75
        second = 2.0 if first >= 1.0 and self._stacked(self.cubeC, self.cubeA) else 0.0
        return first, second

    def _check_success(self):
        return self._stacked(self.cubeA, self.cubeB) and self._stacked(self.cubeC, self.cubeA)

    # ------------------------------------------------------------------------------------------------ model
    def _load_model(self):
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        mujoco_arena = TableArena(
            table_full_size=self.table_full_size,
            table_friction=self.table_friction,
            table_offset=self.table_offset,
        )
        mujoco_arena.set_origin([0, 0, 0])
        tex_attrib = {"type": "cube"}
        mat_attrib = {"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"}
        cubes = []
        for name, half, rgba, texture in _CUBES:
            mat = CustomMaterial(
                texture=texture,
                tex_name=f"{name}_tex",
                mat_name=f"{name}_mat",
                tex_attrib=tex_attrib,
                mat_attrib=mat_attrib,
            )
            cubes.append(
                BoxObject(name=name, size_min=[half] * 3, size_max=[half] * 3, rgba=list(rgba), material=mat)
            )
        self.cubeA, self.cubeB, self.cubeC = cubes
        self.cubes = cubes
        if self.placement_initializer is not None:
            self.placement_initializer.reset()
            self.placement_initializer.add_objects(cubes)
        else:
            self.placement_initializer = UniformRandomSampler(
                name="ObjectSampler",
                mujoco_objects=cubes,
                x_range=[-0.10, 0.10],
                y_range=[-0.10, 0.10],
                rotation=None,
                ensure_object_boundary_in_range=False,
                ensure_valid_placement=True,
                reference_pos=self.table_offset,
                z_offset=0.01,
                rng=self.rng,
            )
        self.model = ManipulationTask(
            mujoco_arena=mujoco_arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=cubes,
        )

    def _setup_references(self):
        super()._setup_references()
        self.cube_body_ids = {c.name: self.sim.model.body_name2id(c.root_body) for c in self.cubes}

    def _reset_internal(self):
        super()._reset_internal()
        if not self.deterministic_reset:
            for obj_pos, obj_quat, obj in self.placement_initializer.sample().values():
                self.sim.data.set_joint_qpos(
                    obj.joints[0], np.concatenate([np.array(obj_pos), np.array(obj_quat)])
                )

    def _setup_observables(self):
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        modality = "object"
        sensors = []
        for cube in ("cubeA", "cubeB", "cubeC"):

            def _pos(obs_cache, _c=cube):
                return np.array(self.sim.data.body_xpos[self.cube_body_ids[_c]])

            def _quat(obs_cache, _c=cube):
                return convert_quat(np.array(self.sim.data.body_xquat[self.cube_body_ids[_c]]), to="xyzw")

            _pos.__name__, _quat.__name__ = f"{cube}_pos", f"{cube}_quat"
            sensors += [sensor(modality=modality)(_pos), sensor(modality=modality)(_quat)]
        arm_prefixes = self._get_arm_prefixes(self.robots[0], include_robot_name=False)
        full_prefixes = self._get_arm_prefixes(self.robots[0])
        sensors += [
            self._get_obj_eef_sensor(full_pf, f"{cube}_pos", f"{arm_pf}gripper_to_{cube}", modality)
            for arm_pf, full_pf in zip(arm_prefixes, full_prefixes)
            for cube in ("cubeA", "cubeB", "cubeC")
        ]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables
