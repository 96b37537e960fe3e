"""Section 4, the environment: one ``env.step`` against the IK + physics it performs.

``EnvArm`` times ``env.step`` through ``make_env``'s wrappers; ``RawPhysicsArm`` times the IK, the
motor command and the ``stepSimulation`` substeps of the same env called directly. The rest is the
observation, predicates, reward and wrappers.
"""

from __future__ import annotations

import time

import numpy as np

from .arms import Arm, interleave, ratio_numbers, time_ratio
from .checks import ENV_TARGET, Check
from .settings import DOMAIN, SEED, Settings


class EnvArm(Arm):
    """``env.step`` (through ``make_env``'s wrappers) with random actions; resets untimed."""

    name = "env_step"

    def _prepare(self) -> None:
        from serlfd_cli.envs import make_env

        self.env = make_env(DOMAIN)
        self.env.reset(seed=SEED)
        self.actions = np.random.default_rng(SEED).uniform(-1, 1, (4096, 4)).astype(np.float32)

    def _chunk(self, n: int) -> tuple[int, float]:
        env, acts, seconds, cpu = self.env, self.actions, 0.0, 0.0
        for i in range(n):
            a = acts[(self.steps + i) % len(acts)]
            t0, c0 = time.perf_counter(), time.process_time()
            _, _, term, trunc, _ = env.step(a)
            seconds += time.perf_counter() - t0
            cpu += time.process_time() - c0
            if term or trunc:
                env.reset()
        self._chunk_cpu = cpu
        return n, seconds

    def close(self) -> None:
        self.env.close()


class RawPhysicsArm(EnvArm):
    """What one env step must do at least: IK, motor command, ``stepSimulation`` x substeps.

    The Cartesian target (measured pose + action) is computed outside the timed part; the
    episode is reset (untimed) every ``max_episode_steps`` steps, like the env's.
    """

    name = "raw_ik_physics"

    def _chunk(self, n: int) -> tuple[int, float]:
        import pybullet as pb

        u = self.env.unwrapped
        robot, cid, substeps = u.robot, u.sim.cid, u.sim.substeps
        acts, seconds, cpu = self.actions, 0.0, 0.0
        for i in range(n):
            target, yaw = robot.target_from_action(acts[(self.steps + i) % len(acts)])
            t0, c0 = time.perf_counter(), time.process_time()
            q = robot._ik(target, yaw)
            robot._command(q[:7])
            for _ in range(substeps):
                pb.stepSimulation(physicsClientId=cid)
            seconds += time.perf_counter() - t0
            cpu += time.process_time() - c0
            if (self.steps + i + 1) % u.max_episode_steps == 0:
                self.env.reset()
        self.extra["substeps"] = substeps
        self._chunk_cpu = cpu
        return n, seconds


def run_env(s: Settings, log) -> Check:
    env_arm, raw = EnvArm(), RawPhysicsArm()
    envs = Settings(**{**s.__dict__, "steps": s.steps * 2})  # env steps are cheap: twice the count
    interleave([env_arm, raw], envs, log)
    return Check(
        "env",
        "4 env.step vs IK + physics substeps (time)",
        time_ratio(env_arm, raw),
        ENV_TARGET,
        "max",
        f"env.step {1e6 * env_arm.s_per_step:.0f} vs raw {1e6 * raw.s_per_step:.0f} us",
        {"env_step": env_arm.summary(), "raw": raw.summary(), **ratio_numbers(env_arm, raw)},
        cpu_ratio=time_ratio(env_arm, raw, cpu=True),
        compares="time of one env.step (random actions) over the inverse kinematics, motor "
        "commands and stepSimulation substeps it performs, called directly on the same "
        "pybullet client",
    )
