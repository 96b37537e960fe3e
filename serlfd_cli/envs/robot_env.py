"""RobotEnv: a gymnasium env = PyBulletSim + PandaRobot + one task (panda-gym style composition).

Observation: a flat ``Box(float32)`` ``[raw state, predicate values]`` (layouts in ``robot_tasks``);
``split_observation(obs, len(env.predicate_names))`` gives them back separately. Action: ``[dx, dy,
dz, dyaw]`` in [-1, 1], scaled to the task's per-step limits (``robot_tasks.TaskConfig``). The env ends
its own episodes: ``terminated`` on success or failure (``off_table``), ``truncated`` after
``max_episode_steps`` (``failure="timeout"``).

Determinism: the world is built once and snapshotted (``saveState``); every reset restores that
snapshot, so a run is the same whenever its seed is. A reset does not put back all of pybullet's
contact state (the robot's contact manifolds, whose order depends on the earlier episodes), so a
fresh env is not a used one: ``world_state``/``load_world_state`` carry the live world, manifolds
included, and a resumed run loads its checkpoint's (``tests/test_resume.py``).

Keyboard: ``ROBOT_KEYMAP`` maps each key to the unit action one key press sends (one env step).
``gui=True`` or ``render_mode="human"`` opens the pybullet GUI (keyboard collection only), its camera
above the table with the robot at the bottom so that the keys match the screen (``view_frame``
renders the same view off-screen); ``render_mode="rgb_array"`` renders 128 x 128
TinyRenderer frames from beyond the far edge of the table, looking back at the robot (so the robot's
left, +y, is on the frame's right).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from serlfd_cli.envs.bullet import pb
from serlfd_cli.envs.panda import PandaRobot
from serlfd_cli.envs.predicates import LAYOUTS
from serlfd_cli.envs.robot_tasks import TASKS, RobotTask
from serlfd_cli.envs.sim import PyBulletSim

ROBOT_KEYMAP: dict[str, np.ndarray] = {
    "w": np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32),  # +x (away from the robot)
    "s": np.array([-1.0, 0.0, 0.0, 0.0], dtype=np.float32),  # -x (towards the robot)
    "a": np.array([0.0, 1.0, 0.0, 0.0], dtype=np.float32),  # +y (the robot's left)
    "d": np.array([0.0, -1.0, 0.0, 0.0], dtype=np.float32),  # -y (the robot's right)
    "r": np.array([0.0, 0.0, 1.0, 0.0], dtype=np.float32),  # +z (up)
    "f": np.array([0.0, 0.0, -1.0, 0.0], dtype=np.float32),  # -z (down)
    "q": np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32),  # +yaw
    "e": np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32),  # -yaw
}

RAW_BOUND = 10.0
# the camera of keyboard collection (the GUI window and the live Rerun view): from above the
# work area, the robot at the bottom of the picture
VIEW_CAMERA = {"distance": 0.9, "yaw": -90.0, "pitch": -89.0}
# where the task checks its contacts during the physics of one step (every this many substeps)
SUBSTEP_HOOK_EVERY = 4


class RobotEnv(gym.Env):
    """One of the three SERLfD robot domains; ``task`` in {"push-simple", "push", "remove-and-push"}."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 12}
    ENV_VERSION = 1

    def __init__(
        self,
        task: str = "push-simple",
        render_mode: str | None = None,
        *,
        gui: bool = False,
        render_width: int = 128,
        render_height: int = 128,
        ee_step: float | None = None,
        yaw_step: float | None = None,
        substeps: int | None = None,
        panda_meshes: str | None = None,
        task_options: dict[str, Any] | None = None,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown robot task {task!r}; choose from {sorted(TASKS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        self.task: RobotTask = TASKS[task]()
        if task_options:  # e.g. the authors' settings, ``fidelity.authors_task_options``
            self.task.configure(**task_options)
        cfg = self.task.config
        self.sim = PyBulletSim(
            gui=gui or render_mode == "human",
            substeps=cfg.substeps if substeps is None else substeps,
            render_width=render_width,
            render_height=render_height,
        )
        self.sim.set_camera(
            target=cfg.camera_target,
            distance=cfg.camera_distance,
            yaw=90.0,
            pitch=cfg.camera_pitch,
            fov=50.0,
        )
        # the GUI (keyboard collection) looks down on the table from behind the robot: screen
        # left = the robot's left = +y = key 'a', screen up = away from the robot = +x = key 'w'
        self.sim.set_gui_camera(target=self._view_target(), **VIEW_CAMERA)
        self.robot = PandaRobot(
            self.sim,
            ee_step=cfg.ee_step if ee_step is None else ee_step,
            yaw_step=cfg.yaw_step if yaw_step is None else yaw_step,
            workspace_low=cfg.workspace_low,
            workspace_high=cfg.workspace_high,
            home_position=cfg.home,
            home_yaw=cfg.home_yaw,
            # decimated arm meshes for the TinyRenderer's frames; the GUI draws the full ones
            meshes=panda_meshes or ("full" if self.sim.gui else "light"),
        )
        self.task.build(self.sim, self.robot)
        self.task.set_layout("blue_on_L1")
        self._snapshot = self.sim.save_state()
        self.sim.set_rendering(True)  # the GUI draws from here on (built without drawing)

        self.predicate_names: tuple[str, ...] = tuple(self.task.predicate_names)
        self.max_episode_steps: int = self.task.max_episode_steps
        n_raw, n_pred = self.task.raw_dim, len(self.predicate_names)
        # raw state: positions (metres, within a few of the origin) and Euler angles (within +-pi)
        low = np.concatenate([np.full(n_raw, -RAW_BOUND), -np.ones(n_pred)]).astype(np.float32)
        high = np.concatenate([np.full(n_raw, RAW_BOUND), np.ones(n_pred)]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low=low, high=high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.n_raw = n_raw
        self.steps = 0
        self._done = True

    # --- properties the rest of the project reads ------------------------------------------
    @property
    def colour_layout(self) -> str:
        return self.task.colour_layout

    @property
    def task_name(self) -> str:
        return self.task.name

    # --- gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        layout = options.get("colour_layout")
        if layout is not None and layout not in LAYOUTS:
            raise ValueError(f"colour_layout must be one of {LAYOUTS}, not {layout!r}")
        self.task.before_restore()
        self.robot.reset()  # the fingers leave whatever they touched
        self.sim.restore_state(self._snapshot, self.task.dynamic_bodies())
        self.robot.reset()
        self.task.reset(self.np_random, options)
        self.steps = 0
        self._done = False
        obs, preds = self._observation()
        return obs, self._info(preds, False, None)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        self.robot.set_action(np.asarray(action, dtype=np.float64))
        self._run_physics()
        task = self.task
        task.after_step()
        self.steps += 1
        obs, preds = self._observation()
        reward, success, failure = task.evaluate()
        terminated = bool(success or failure is not None)
        truncated = False
        if not terminated and self.steps >= self.max_episode_steps:
            truncated, failure = True, "timeout"
        self._done = terminated or truncated
        return obs, float(reward), terminated, truncated, self._info(preds, success, failure)

    def world_state(self) -> np.ndarray:
        """The live physics world (contact state included) as bytes, for a checkpoint."""
        return np.frombuffer(self.sim.world_bytes(), dtype=np.uint8).copy()

    def load_world_state(self, state: np.ndarray) -> None:
        """Put back a ``world_state`` of an env built from the same recipe."""
        self.sim.load_world_bytes(np.asarray(state, dtype=np.uint8).tobytes())

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.sim.render()
        return None

    def close(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.close()

    # --- helpers ------------------------------------------------------------------------------
    def _run_physics(self) -> None:
        """The fixed-timestep substeps of one env step (the task checks its contacts in between)."""
        task, cid = self.task, self.sim.cid
        for i in range(self.sim.substeps):
            pb.stepSimulation(physicsClientId=cid)
            if (i + 1) % SUBSTEP_HOOK_EVERY == 0:
                task.substep_hook()

    def _observation(self) -> tuple[np.ndarray, np.ndarray]:
        self.task.observe()
        pos, euler = self.robot.ee_position_euler()
        raw = self.task.raw_state([*pos, *euler])
        preds = self.task.predicates()
        return np.concatenate([raw, preds]).astype(np.float32, copy=False), preds

    def _info(self, preds: np.ndarray, success: bool, failure: str | None) -> dict[str, Any]:
        return {
            "predicates": preds.astype(np.float32, copy=True),
            "predicate_names": self.predicate_names,
            "is_success": bool(success),
            "failure": failure,
        }

    def _view_target(self) -> tuple[float, float, float]:
        return (float(self.task.config.camera_target[0]), 0.0, 0.0)

    def view_frame(self, width: int = 320, height: int = 240) -> np.ndarray:
        """The scene as a person collecting demonstrations sees it (the GUI window's camera:
        from above, the robot at the bottom, its left on the left), as an HxWx3 uint8 frame."""
        return self.sim.render_view(self._view_target(), width=width, height=height, **VIEW_CAMERA)

    def object_positions(self) -> dict[str, np.ndarray]:
        """True positions of the objects present this episode (for scripted demonstrators)."""
        return self.task.object_positions()
