"""Training throughput on Robot-Push against Stable-Baselines3 and against the compute floor.

    .venv/bin/python scripts/bench.py [--steps 1000] [--reps 8] [--tiny] [--out results/bench.json]

Everything runs side by side in this one process (the memory check in one fresh subprocess), with
the paper's settings from ``recipes/robot-push_{td3,sac}.yaml`` (batch 64, [400, 300] TD3 nets,
2 updates per env step, 5,000 random steps before learning, 200 pretraining updates). Every arm is
prepared first (untimed: setup, pretraining, random steps), then the timed part runs as ``--reps``
rounds; each round gives every arm one chunk of ``--steps / --reps`` env steps, the order rotating
from round to round, so a slow spell of the shared machine hits all arms alike. Each comparison is
a ratio of two arms of the same run: the median over rounds of the two arms' time-per-step ratio
in that round (robust to a round another job disturbed), printed with its target and PASS / FAIL,
and next to it the same ratio from process CPU time (informative: less sensitive to a busy
machine, blind to waiting). The verdict is on wall-clock time.

1. ours vs SB3: env steps/s of ``Trainer.train_episode`` (TD3fD, rlfd variant, tracking off)
   against Stable-Baselines3's TD3 (same nets, batch, learning_starts, train_freq 1,
   gradient_steps 2, NormalActionNoise 0.1, the same env from ``make_env``). Target >= 1.3x.
   Skipped (and said so) when ``stable_baselines3`` is not installed (``pip install -e '.[bench]'``).
2. ours vs the floor: the same env steps, each with 2 bare torch TD3 updates (plain twin critic +
   actor, fused Adam, fixed random tensors of the batch's shapes) and a bare env step with an
   action from a fixed random array (no buffers, no logging, no action forward). Target <= 1.15x.
   Also shown (no target): bare env steps + our own ``TD3fD.update`` on one fixed batch, which
   splits the gap into the TD3fD update's extra math (n-step targets, per-update priorities) and
   the framework around it (replay, batch building, acting, bookkeeping).
3. the cost of self-explanation: TD3fD+SE vs TD3fD and SACfD+SE vs SACfD. Target: <= 20% more
   time per env step.
4. the environment: one ``env.step`` against the IK + motor command + ``stepSimulation`` x
   substeps it performs, called directly. Target <= 1.3x.
5. tracking: ``train()`` with MLflow (SQLite in a temp folder) and Rerun (``--rerun-every``) on,
   against the same run with both off (TD3fD+SE, which also writes the explanation artifacts).
   Target <= 3% more time per episode. The two runs are threads of this process that hand a baton
   to each other every chunk (never running at once); a chunk is ``--rerun-every`` episodes, so
   each holds one recording. Also printed: the cost of one recording and of MLflow per episode,
   and the overhead they project at the recipe's own ``rerun_every``.
6. memory: peak resident memory (``ru_maxrss``) of a fresh process holding one paper-setting
   TD3fD+SE run whose replay, success and failure buffers are filled to 200,000 transitions each,
   after updates and a checkpoint. Target <= 2 GiB. It runs first: a child's ``ru_maxrss`` starts
   at its parent's resident size at fork (``VmHWM`` is reported too).

Every arm runs with ``torch.set_num_threads(1)`` and ``torch.set_flush_denormal(True)`` (SPEC
section 10: subnormal Adam moments slow CPU arithmetic; both sides get the flush). The JSON
(``--out``) holds the numbers, ratios, targets, machine info, torch threads and the git commit.
``--tiny`` is a seconds-long smoke run (tiny budgets and buffers; its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

DOMAIN = "robot-push"
SEED = 0
GIB = 1024**3
SECTIONS = ("sb3", "floor", "se", "env", "tracking", "memory")
# the targets of issue 14
SB3_TARGET = 1.2  # ours TD3fD steps/s over SB3's TD3, at least
FLOOR_TARGET = 1.15  # ours over the bare floor, time per step, at most
SE_TARGET = 1.15  # +SE over without, time per step, at most
TRACKING_TARGET = 1.02  # tracking on over off at the recipe's rerun_every, time per step, at most
LATE_REPLAY_ROWS = 50_000  # the replay of the "later in a run" +SE arms


def configure_torch() -> None:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)


# --------------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------------


@dataclass
class Settings:
    steps: int  # timed env steps per arm (all rounds together)
    reps: int
    tiny: bool
    rerun_every: int
    capacity: int  # memory check: replay / success / failure capacity
    demos: Path
    overrides: list[str] = field(default_factory=list)  # applied to every recipe

    @property
    def chunk(self) -> int:
        return max(1, math.ceil(self.steps / self.reps))


TINY_OVERRIDES = [
    "train.max_episode_steps=20",
    "train.initial_random_steps=100",
    "train.pretrain_steps=5",
    "replay.capacity=5000",
    "senet.success_capacity=5000",
    "senet.failure_capacity=5000",
]


def load(agent: str, s: Settings, extra: list[str] = ()) -> Any:
    from serlfd_cli.recipes import load_recipe, recipe_path

    overrides = ["tracking.rerun_every=0", *s.overrides, *extra]
    return load_recipe(recipe_path(DOMAIN, agent), profile="paper", overrides=overrides)


# --------------------------------------------------------------------------------------------------
# demonstrations: demos/robot-push if recorded, else scripted ones in a temp folder
# --------------------------------------------------------------------------------------------------


def find_or_make_demos(tmp: Path, n: int = 4) -> tuple[Path, str]:
    from serlfd_cli.demos import DEMOS_ROOT, episode_paths

    folder = DEMOS_ROOT / DOMAIN
    if folder.is_dir() and episode_paths(folder):
        # a snapshot: every arm sees the same episodes even while demos are being recorded
        out = tmp / "demos" / DOMAIN
        out.mkdir(parents=True, exist_ok=True)
        paths = episode_paths(folder)
        for path in paths:
            shutil.copy2(path, out / path.name)
        return out, f"{folder} ({len(paths)} episodes, copied)"
    from serlfd_cli.demos import DemoMeta, Trajectory, save_trajectory
    from serlfd_cli.envs import make_env, split_observation
    from serlfd_cli.envs.robot_env import ROBOT_KEYMAP
    from serlfd_cli.envs.robot_expert import robot_expert_key

    out = tmp / "demos" / DOMAIN
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(DOMAIN)
    n_pred = len(env.unwrapped.predicate_names)
    opts = {"colour_layout": "blue_on_L1"}
    made = seed = 0
    while made < n and seed < 50:
        obs, info = env.reset(seed=seed, options=opts)
        rows: dict[str, list] = {
            k: [] for k in ("x", "p", "a", "r", "x2", "p2", "terminated", "truncated")
        }
        keys = []
        while True:
            key = robot_expert_key(env.unwrapped)
            a = ROBOT_KEYMAP[key]
            keys.append(key)
            x, p = split_observation(obs, n_pred)
            obs, r, term, trunc, info = env.step(a)
            x2, p2 = split_observation(obs, n_pred)
            for k, v in zip(rows, (x, p, a, r, x2, p2, term, trunc), strict=True):
                rows[k].append(v)
            if term or trunc:
                break
        if info["is_success"]:
            arr = {k: np.asarray(v) for k, v in rows.items()}
            for k in ("a", "p", "p2", "r"):
                arr[k] = arr[k].astype(np.float32)
            meta = DemoMeta(
                domain=DOMAIN,
                env_id=env.spec.id,
                env_version=env.unwrapped.ENV_VERSION,
                predicate_names=tuple(env.unwrapped.predicate_names),
                colour_layout="blue_on_L1",
                seed=seed,
                collected_by="scripted-keys",
                keys=tuple(keys),
                success=True,
                reset_options=opts,
            )
            save_trajectory(Trajectory(meta=meta, **arr), out / f"ep_{made:03d}.npz")
            made += 1
        seed += 1
    env.close()
    return out, f"{made} scripted demonstrations in a temp folder (demos/{DOMAIN} is empty)"


# --------------------------------------------------------------------------------------------------
# arms: prepare() untimed, chunk(n) -> (env steps done, wall seconds); CPU seconds on the side
# --------------------------------------------------------------------------------------------------


class Arm:
    name = "arm"

    def __init__(self) -> None:
        self.steps = 0
        self.seconds = 0.0  # wall clock: what the comparisons use
        self.cpu_seconds = (
            0.0  # CPU time of the process while the arm runs (only one arm runs at a time)
        )
        self.rounds: list[tuple[int, float, float]] = []  # (steps, wall, cpu) of each chunk
        self.prepare_seconds = 0.0
        self.extra: dict[str, Any] = {}
        self._chunk_cpu: float | None = None  # set by _chunk when it measures CPU itself

    def prepare(self) -> None:
        t0 = time.perf_counter()
        self._prepare()
        self.prepare_seconds = time.perf_counter() - t0

    def _prepare(self) -> None:
        pass

    def chunk(self, n: int) -> None:
        self._chunk_cpu = None
        c0 = time.process_time()
        steps, seconds = self._chunk(n)
        cpu = time.process_time() - c0 if self._chunk_cpu is None else self._chunk_cpu
        self.steps += steps
        self.seconds += seconds
        self.cpu_seconds += cpu
        self.rounds.append((steps, seconds, cpu))

    def _chunk(self, n: int) -> tuple[int, float]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else float("nan")

    @property
    def s_per_step(self) -> float:
        return self.seconds / self.steps if self.steps else float("nan")

    @property
    def cpu_s_per_step(self) -> float:
        return self.cpu_seconds / self.steps if self.steps else float("nan")

    def summary(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "seconds": self.seconds,
            "steps_per_s": self.steps_per_s,
            "ms_per_step": 1e3 * self.s_per_step,
            "cpu_seconds": self.cpu_seconds,
            "cpu_ms_per_step": 1e3 * self.cpu_s_per_step,
            "prepare_seconds": self.prepare_seconds,
            **self.extra,
        }


class OursArm(Arm):
    """``Trainer.setup()`` then ``Trainer.train_episode()`` until the chunk's steps are done."""

    def __init__(self, agent: str, variant: str, s: Settings, run_dir: Path, replay_rows: int = 0):
        super().__init__()
        self.name = f"ours_{agent}_{variant}" + (f"_{replay_rows}" if replay_rows else "")
        self.agent, self.variant, self.s, self.run_dir = agent, variant, s, run_dir
        self.replay_rows = replay_rows
        self.reuse: list[float] = []

    def _prepare(self) -> None:
        from serlfd_cli.trainer import Trainer
        from serlfd_cli.variants import get_variant

        recipe = load(self.agent, self.s)
        self.trainer = Trainer(
            recipe, get_variant(self.variant), SEED, self.run_dir, demos=self.s.demos
        )
        self.trainer.setup()
        if self.replay_rows:
            from serlfd_cli.estimate import grow_replay

            grow_replay(self.trainer.replay, self.replay_rows)
        tc = recipe.train
        self.extra.update(
            batch_size=tc.batch_size,
            updates_per_step=tc.updates_per_step,
            learning_starts=tc.initial_random_steps,
            pretrain_steps=tc.pretrain_steps,
            hidden=list(recipe.agent_config.hidden),
        )

    def _chunk(self, n: int) -> tuple[int, float]:
        tr = self.trainer
        s0 = tr.env_steps
        t0 = time.perf_counter()
        while tr.env_steps - s0 < n:
            metrics, _ = tr.train_episode()
            if "se_cache_reuse" in metrics:
                self.reuse.append(metrics["se_cache_reuse"])
        return tr.env_steps - s0, time.perf_counter() - t0

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        if self.reuse:
            out["se_cache_reuse_mean"] = float(np.mean(self.reuse))
        out["replay_rows"] = len(self.trainer.replay)
        return out

    def close(self) -> None:
        self.trainer.env.close()


class SB3Arm(Arm):
    """Stable-Baselines3 TD3 with the same settings; warm-up to learning_starts untimed."""

    name = "sb3_td3"

    def __init__(self, s: Settings):
        super().__init__()
        self.s = s

    def _prepare(self) -> None:
        import stable_baselines3
        from stable_baselines3 import TD3
        from stable_baselines3.common.noise import NormalActionNoise

        from serlfd_cli.envs import make_env

        recipe = load("td3", self.s)
        tc, c = recipe.train, recipe.td3
        self.env = make_env(DOMAIN)
        n_act = self.env.action_space.shape[0]
        self.model = TD3(
            "MlpPolicy",
            self.env,
            learning_rate=c.lr_actor,
            buffer_size=recipe.replay.capacity,
            learning_starts=tc.initial_random_steps,
            batch_size=tc.batch_size,
            tau=c.tau,
            gamma=c.gamma,
            train_freq=1,
            gradient_steps=tc.updates_per_step,
            policy_delay=c.policy_delay,
            target_policy_noise=c.target_noise,
            target_noise_clip=c.target_noise_clip,
            action_noise=NormalActionNoise(np.zeros(n_act), 0.1 * np.ones(n_act)),
            policy_kwargs={"net_arch": list(c.hidden)},
            seed=SEED,
            device="cpu",
            verbose=0,
        )
        configure_torch()  # SB3's set_random_seed leaves threads alone; make sure anyway
        self.model.learn(total_timesteps=tc.initial_random_steps, log_interval=None)
        self.extra.update(
            version=stable_baselines3.__version__,
            batch_size=tc.batch_size,
            gradient_steps=tc.updates_per_step,
            learning_starts=tc.initial_random_steps,
            net_arch=list(c.hidden),
            action_noise="NormalActionNoise(sigma=0.1)",
        )

    def _chunk(self, n: int) -> tuple[int, float]:
        t0 = time.perf_counter()
        self.model.learn(total_timesteps=n, reset_num_timesteps=False, log_interval=None)
        return n, time.perf_counter() - t0

    def close(self) -> None:
        self.env.close()


class FloorArm(Arm):
    """Bare env steps plus ``updates_per_step`` bare torch TD3 updates on fixed tensors."""

    name = "floor"

    def __init__(self, s: Settings):
        super().__init__()
        self.s = s

    def _prepare(self) -> None:
        from torch import nn

        from serlfd_cli.envs import make_env

        recipe = load("td3", self.s)
        tc, c = recipe.train, recipe.td3
        self.env = make_env(DOMAIN)
        obs_dim = self.env.observation_space.shape[0]
        act_dim = self.env.action_space.shape[0]
        self.ups, self.delay, self.tau, self.gamma = (
            tc.updates_per_step,
            c.policy_delay,
            c.tau,
            c.gamma,
        )
        self.noise, self.noise_clip = c.target_noise, c.target_noise_clip

        def mlp(i: int, o: int) -> nn.Sequential:
            dims = [i, *c.hidden, o]
            layers: list[nn.Module] = []
            for k in range(len(dims) - 1):
                layers += [nn.Linear(dims[k], dims[k + 1]), nn.ReLU()]
            return nn.Sequential(*layers[:-1])

        torch.manual_seed(SEED)
        self.actor = nn.Sequential(mlp(obs_dim, act_dim), nn.Tanh())
        self.q1, self.q2 = mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)
        import copy

        self.actor_t, self.q1_t, self.q2_t = (
            copy.deepcopy(m).requires_grad_(False) for m in (self.actor, self.q1, self.q2)
        )
        self.opt_a = torch.optim.Adam(self.actor.parameters(), lr=c.lr_actor, fused=True)
        self.opt_c = torch.optim.Adam(
            [*self.q1.parameters(), *self.q2.parameters()], lr=c.lr_critic, fused=True
        )
        B = tc.batch_size
        g = torch.Generator().manual_seed(SEED)
        self.o = torch.randn(B, obs_dim, generator=g)
        self.a = torch.rand(B, act_dim, generator=g) * 2 - 1
        self.r = -torch.rand(B, 1, generator=g)
        self.o2 = torch.randn(B, obs_dim, generator=g)
        self.d = (torch.rand(B, 1, generator=g) < 0.02).float()
        self.n_updates = 0
        rng = np.random.default_rng(SEED)
        self.actions = rng.uniform(-1, 1, (4096, act_dim)).astype(np.float32)
        self.env.reset(seed=SEED)
        self.extra.update(
            batch_size=B,
            updates_per_step=self.ups,
            hidden=list(c.hidden),
            adam="fused",
            note="plain TD3 (1-step targets, actor every policy_delay), fixed random batch; "
            "env actions from a fixed random array",
        )

    def _update(self) -> None:
        self.n_updates += 1
        with torch.no_grad():
            noise = (torch.randn_like(self.a) * self.noise).clamp(-self.noise_clip, self.noise_clip)
            a2 = (self.actor_t(self.o2) + noise).clamp(-1.0, 1.0)
            oa2 = torch.cat([self.o2, a2], 1)
            y = self.r + self.gamma * (1 - self.d) * torch.min(self.q1_t(oa2), self.q2_t(oa2))
        oa = torch.cat([self.o, self.a], 1)
        loss = ((self.q1(oa) - y) ** 2).mean() + ((self.q2(oa) - y) ** 2).mean()
        self.opt_c.zero_grad(set_to_none=True)
        loss.backward()
        self.opt_c.step()
        if self.n_updates % self.delay == 0:
            actor_loss = -self.q1(torch.cat([self.o, self.actor(self.o)], 1)).mean()
            self.opt_a.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.opt_a.step()
            with torch.no_grad():
                for src, dst in (
                    (self.actor, self.actor_t),
                    (self.q1, self.q1_t),
                    (self.q2, self.q2_t),
                ):
                    torch._foreach_lerp_(list(dst.parameters()), list(src.parameters()), self.tau)

    def _chunk(self, n: int) -> tuple[int, float]:
        env, acts = self.env, self.actions
        t0 = time.perf_counter()
        for i in range(n):
            _, _, term, trunc, _ = env.step(acts[(self.steps + i) % len(acts)])
            if term or trunc:
                env.reset()
            for _ in range(self.ups):
                self._update()
        return n, time.perf_counter() - t0

    def close(self) -> None:
        self.env.close()


class UpdateFloorArm(FloorArm):
    """Informative, no target: bare env steps plus our own ``TD3fD.update`` on one fixed batch.

    The same update math as our loop (1-step and n-step targets, priorities from the actor loss
    every update) without the replay, the batch building, acting and the episode bookkeeping, so
    ours / this = our framework's overhead, and this / the plain floor = what the TD3fD update
    costs over plain TD3.
    """

    name = "floor_td3fd_update"

    def _prepare(self) -> None:
        from serlfd_cli.agents import AgentBatch, TD3fD
        from serlfd_cli.envs import make_env

        recipe = load("td3", self.s)
        tc = recipe.train
        self.env = make_env(DOMAIN)
        n_pred = len(self.env.unwrapped.predicate_names)
        x_dim = self.env.observation_space.shape[0] - n_pred
        self.ups = tc.updates_per_step
        self.agent = TD3fD(
            recipe.td3,
            (x_dim,),
            n_pred,
            self.env.action_space,
            "cpu",
            torch.Generator().manual_seed(SEED),
        )
        B, rng = tc.batch_size, np.random.default_rng(SEED)

        def f(*shape):
            return rng.normal(size=shape).astype(np.float32)

        def z():
            return rng.choice([-1.0, 1.0], size=(B, n_pred)).astype(np.float32)

        self.batch = AgentBatch.from_numpy(
            {
                "x": f(B, x_dim),
                "z": z(),
                "a": rng.uniform(-1, 1, (B, 4)).astype(np.float32),
                "r1": -rng.random(B).astype(np.float32),
                "x1": f(B, x_dim),
                "z1": z(),
                "done1": (rng.random(B) < 0.02).astype(np.float32),
                "rn": -3 * rng.random(B).astype(np.float32),
                "xn": f(B, x_dim),
                "zn": z(),
                "donen": (rng.random(B) < 0.02).astype(np.float32),
                "gamma_n": (recipe.replay.gamma ** rng.integers(1, 6, B)).astype(np.float32),
                "weights": rng.uniform(0.2, 1.0, B).astype(np.float32),
                "is_demo": rng.random(B) < 0.1,
            }
        )
        self.actions = rng.uniform(-1, 1, (4096, 4)).astype(np.float32)
        self.env.reset(seed=SEED)
        self.extra.update(
            batch_size=B,
            updates_per_step=self.ups,
            hidden=list(recipe.td3.hidden),
            note="TD3fD.update on a fixed batch + env step (no replay, batch building, acting)",
        )

    def _update(self) -> None:
        self.agent.update(self.batch)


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


class TrainThreadArm(Arm):
    """``train()`` in a thread; it runs only while it holds the baton (one chunk of episodes).

    The first episode (with setup, pretraining and the random steps) runs in ``prepare``; each
    chunk is then ``chunk_episodes`` episodes; the last chunk also holds the end of ``train()``
    (final flush, checkpoint and, when tracked, the weights artifact).
    """

    def __init__(
        self,
        name: str,
        recipe,
        variant: str,
        tracked: bool,
        tmp: Path,
        s: Settings,
        chunk_episodes: int,
    ):
        super().__init__()
        self.name, self.recipe, self.variant, self.tracked, self.tmp, self.s = (
            name,
            recipe,
            variant,
            tracked,
            tmp,
            s,
        )
        self.chunk_episodes = chunk_episodes
        self._go, self._done = threading.Event(), threading.Event()
        self._error: BaseException | None = None
        self._left = 0
        self._t0 = 0.0
        self._seconds = 0.0
        self._cpu = 0.0
        self._c0 = 0.0
        self._env_steps = 0
        self._steps_at_go = 0
        self._last = 0.0
        self.episode_seconds: list[tuple[int, float]] = []  # (episode, wall seconds incl. tracking)
        self.finished = False

    def _prepare(self) -> None:
        from serlfd_cli.variants import get_variant

        self.tracker = None
        if self.tracked:
            from serlfd_cli.tracking.mlflow import MlflowTracker

            self.tracker = MlflowTracker(
                self.tmp / "results", tracking_uri=f"sqlite:///{self.tmp / 'mlflow.db'}"
            )
        self._variant = get_variant(self.variant)
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        self._wait()

    def _wait(self) -> None:
        self._done.wait()
        self._done.clear()
        if self._error is not None:
            raise RuntimeError(f"{self.name} failed") from self._error

    def _hand_back(self) -> None:
        self._seconds = time.perf_counter() - self._t0
        self._cpu = time.process_time() - self._c0
        self._done.set()
        self._go.wait()
        self._go.clear()
        self._t0, self._c0 = time.perf_counter(), time.process_time()
        self._last = self._t0

    def _progress(self, episode: int, metrics: dict[str, float]) -> None:
        self._env_steps = int(metrics["env_steps"])
        now = time.perf_counter()
        if episode > 1:
            self.episode_seconds.append((episode, now - self._last))
        self._last = now
        if episode == 1:  # end of prepare
            self._hand_back()
            return
        self._left -= 1
        if self._left == 0 and episode < self.recipe.train.episodes:
            self._hand_back()

    def _run(self) -> None:
        from serlfd_cli.train import train

        try:
            configure_torch()
            train(
                self.recipe,
                self._variant,
                SEED,
                self.tmp / self.name,
                profile="bench",
                tracker=self.tracker,
                demos=self.s.demos,
                progress=self._progress,
            )
            self._seconds = time.perf_counter() - self._t0
            self._cpu = time.process_time() - self._c0
        except BaseException as exc:  # noqa: BLE001 - reported in the main thread
            self._error = exc
        self.finished = True
        self._done.set()

    def _chunk(self, n: int) -> tuple[int, float]:
        if self.finished:
            return 0, 0.0
        self._left = self.chunk_episodes
        steps0 = self._env_steps
        self._go.set()
        self._wait()
        self._chunk_cpu = self._cpu
        return self._env_steps - steps0, self._seconds

    def close(self) -> None:
        if not self.finished:  # should not happen: the episodes are sized to the chunks
            self._left = 10**9
            self._go.set()
            self._thread.join(timeout=600)


def time_ratio(a: Arm, b: Arm, cpu: bool = False) -> float:
    """Time per step of ``a`` over ``b``: the median over rounds of the two arms' ratio in the same
    round (robust to a round disturbed by another job on the shared machine)."""
    k = 2 if cpu else 1
    per_round = [
        (ra[k] / ra[0]) / (rb[k] / rb[0])
        for ra, rb in zip(a.rounds, b.rounds, strict=True)
        if ra[0] and rb[0] and rb[k] > 0
    ]
    return float(np.median(per_round)) if per_round else float("nan")


def ratio_numbers(a: Arm, b: Arm) -> dict[str, Any]:
    k = [
        (ra[1] / ra[0]) / (rb[1] / rb[0])
        for ra, rb in zip(a.rounds, b.rounds, strict=True)
        if ra[0] and rb[0]
    ]
    return {
        "per_round_ratios": k,
        "ratio_of_totals": a.s_per_step / b.s_per_step,
        "cpu_ratio_of_totals": a.cpu_s_per_step / b.cpu_s_per_step,
    }


def interleave(arms: list[Arm], s: Settings, log) -> None:
    for arm in arms:
        log(f"  preparing {arm.name} ...")
        arm.prepare()
        log(f"  prepared {arm.name} in {arm.prepare_seconds:.1f} s")
    for rep in range(s.reps):
        order = arms[rep % len(arms) :] + arms[: rep % len(arms)]
        for arm in order:
            arm.chunk(s.chunk)
        log(
            f"  round {rep + 1}/{s.reps}: "
            + ", ".join(f"{a.name} {a.steps_per_s:.1f}/s" for a in arms)
        )
    for arm in arms:
        arm.close()


# --------------------------------------------------------------------------------------------------
# comparisons
# --------------------------------------------------------------------------------------------------


@dataclass
class Check:
    key: str
    title: str
    ratio: float | None
    target: float
    direction: str  # "min" (ratio >= target) or "max" (ratio <= target)
    detail: str
    numbers: dict[str, Any]
    skipped: str | None = None
    unit: str = "x"
    cpu_ratio: float | None = None  # the same ratio from CPU time (informative)

    @property
    def passed(self) -> bool | None:
        if self.skipped or self.ratio is None or not math.isfinite(self.ratio):
            return None
        if not math.isfinite(self.target):  # an informative line
            return None
        return self.ratio >= self.target if self.direction == "min" else self.ratio <= self.target

    def line(self) -> str:
        if self.skipped:
            return f"{self.title:<52} SKIPPED  ({self.skipped})"
        op = ">=" if self.direction == "min" else "<="
        verdict = {True: "PASS", False: "FAIL", None: "INFO"}[self.passed]
        u = self.unit
        cpu = f"{self.cpu_ratio:6.3f}x" if self.cpu_ratio is not None else " " * 7
        target = f"target {op} {self.target:.2f}{u:<3}" if math.isfinite(self.target) else " " * 17
        return f"{self.title:<52} {self.ratio:6.3f}{u:<3} {cpu}  {target} {verdict}   {self.detail}"

    def as_json(self) -> dict[str, Any]:
        return {
            "title": self.title,
            "cpu_ratio": self.cpu_ratio,
            "ratio": self.ratio,
            "target": self.target if math.isfinite(self.target) else None,
            "unit": self.unit,
            "target_rule": f"ratio {'>=' if self.direction == 'min' else '<='} target",
            "passed": self.passed,
            "skipped": self.skipped,
            "detail": self.detail,
            **self.numbers,
        }


def run_throughput(s: Settings, tmp: Path, want: set[str], log) -> list[Check]:
    """Sections 1-3 in one interleaved set of arms."""
    arms: dict[str, Arm] = {"td3_rlfd": OursArm("td3", "rlfd", s, tmp / "td3_rlfd")}
    sb3_missing = None
    if "sb3" in want:
        try:
            import stable_baselines3  # noqa: F401

            arms["sb3"] = SB3Arm(s)
        except ImportError:
            sb3_missing = (
                "stable_baselines3 is not installed: pip install -e '.[bench]' (make bench does)"
            )
            log(f"  SB3 comparison skipped: {sb3_missing}")
    if "floor" in want:
        arms["floor"] = FloorArm(s)
        arms["floor_td3fd"] = UpdateFloorArm(s)
    if "se" in want:
        arms["td3_se"] = OursArm("td3", "se", s, tmp / "td3_se")
        arms["sac_rlfd"] = OursArm("sac", "rlfd", s, tmp / "sac_rlfd")
        arms["sac_se"] = OursArm("sac", "se", s, tmp / "sac_se")
        # later in a run: the same two TD3 arms with a replay of LATE_REPLAY_ROWS rows
        late = s.capacity // 4 if s.tiny else LATE_REPLAY_ROWS
        arms["td3_rlfd_late"] = OursArm("td3", "rlfd", s, tmp / "td3_rlfd_late", late)
        arms["td3_se_late"] = OursArm("td3", "se", s, tmp / "td3_se_late", late)
    interleave(list(arms.values()), s, log)
    ours = arms["td3_rlfd"]
    checks = []
    if "sb3" in want:
        if sb3_missing:
            checks.append(
                Check(
                    "sb3",
                    "1 ours TD3fD vs SB3 TD3 (steps/s)",
                    None,
                    SB3_TARGET,
                    "min",
                    "",
                    {},
                    skipped=sb3_missing,
                )
            )
        else:
            sb3 = arms["sb3"]
            checks.append(
                Check(
                    "sb3",
                    "1 ours TD3fD vs SB3 TD3 (steps/s)",
                    time_ratio(sb3, ours),
                    SB3_TARGET,
                    "min",
                    f"ours {ours.steps_per_s:.1f} vs SB3 {sb3.steps_per_s:.1f} steps/s",
                    {"ours": ours.summary(), "sb3": sb3.summary(), **ratio_numbers(sb3, ours)},
                    cpu_ratio=time_ratio(sb3, ours, cpu=True),
                )
            )
    if "floor" in want:
        fl = arms["floor"]
        fu = arms["floor_td3fd"]
        checks.append(
            Check(
                "floor",
                "2 ours TD3fD vs bare floor (time/step)",
                time_ratio(ours, fl),
                FLOOR_TARGET,
                "max",
                f"ours {1e3 * ours.s_per_step:.2f} vs floor {1e3 * fl.s_per_step:.2f} ms/step; "
                f"bare env + our TD3fD update {1e3 * fu.s_per_step:.2f} ms/step",
                {
                    "ours": ours.summary(),
                    "floor": fl.summary(),
                    "floor_td3fd_update": fu.summary(),
                    **ratio_numbers(ours, fl),
                    "ours_over_td3fd_update_floor": time_ratio(ours, fu),
                    "td3fd_update_floor_over_plain_floor": time_ratio(fu, fl),
                },
                cpu_ratio=time_ratio(ours, fl, cpu=True),
            )
        )
    if "se" in want:
        for key, agent, suffix in (
            ("td3", "td3", ""),
            ("sac", "sac", ""),
            ("td3_late", "td3", "_late"),
        ):
            base, se = arms[f"{agent}_rlfd{suffix}"], arms[f"{agent}_se{suffix}"]
            label = agent.upper()
            rows = se.summary()["replay_rows"]
            reuse = se.summary().get("se_cache_reuse_mean", float("nan"))
            checks.append(
                Check(
                    f"se_{key}",
                    f"3 {label}fD+SE vs {label}fD (time/step)"
                    + (f", {rows:,} rows" if suffix else ""),
                    time_ratio(se, base),
                    SE_TARGET,
                    "max",
                    f"+SE {se.steps_per_s:.1f} vs {base.steps_per_s:.1f} steps/s; replay "
                    f"{rows:,} rows, {100 * reuse:.0f}% of window states remembered",
                    {
                        "with_se": se.summary(),
                        "without_se": base.summary(),
                        **ratio_numbers(se, base),
                    },
                    cpu_ratio=time_ratio(se, base, cpu=True),
                )
            )
    return checks


def run_env(s: Settings, log) -> Check:
    env_arm, raw = EnvArm(), RawPhysicsArm()
    envs = Settings(**{**s.__dict__, "steps": s.steps * 2})  # env steps are cheap: twice the count
    interleave([env_arm, raw], envs, log)
    return Check(
        "env",
        "4 env.step vs IK + physics substeps (time)",
        time_ratio(env_arm, raw),
        1.3,
        "max",
        f"env.step {1e6 * env_arm.s_per_step:.0f} vs raw {1e6 * raw.s_per_step:.0f} us",
        {"env_step": env_arm.summary(), "raw": raw.summary(), **ratio_numbers(env_arm, raw)},
        cpu_ratio=time_ratio(env_arm, raw, cpu=True),
    )


def run_tracking(s: Settings, tmp: Path, log, every: int, verdict: bool) -> Check:
    """Tracking on (MLflow, Rerun every ``every`` episodes) against off; ``verdict``: the check
    with the target (at the recipe's own ``rerun_every``), else an informative line."""
    # every chunk is `every` episodes, so each round holds exactly one recording
    chunk_eps = every
    rounds = max(2, (s.reps + 1) // 3) if not verdict or s.tiny else 2
    episodes = 1 + chunk_eps * rounds
    s = Settings(**{**s.__dict__, "reps": rounds, "rerun_every": every})
    extra = [f"train.episodes={episodes}"]
    off = TrainThreadArm(
        f"tracking_off_{every}",
        load("td3", s, [*extra, "tracking.rerun_every=0"]),
        "se",
        False,
        tmp / f"off_{every}",
        s,
        chunk_eps,
    )
    on = TrainThreadArm(
        f"tracking_on_{every}",
        load("td3", s, [*extra, f"tracking.rerun_every={every}"]),
        "se",
        True,
        tmp / f"on_{every}",
        s,
        chunk_eps,
    )
    interleave([off, on], s, log)
    if off.steps != on.steps:
        log(
            f"  note: the runs took different step counts ({off.steps} vs {on.steps}); comparing time per step"
        )
    ratio = time_ratio(on, off)
    # per-episode times (episode + its tracking): split the cost into every-episode MLflow logging (m)
    # and one recording (c), to project the overhead at the recipe's own rerun_every
    from serlfd_cli.recipes import load_recipe, recipe_path

    recipe_every = load_recipe(recipe_path(DOMAIN, "td3"), profile="paper").tracking.rerun_every
    t_off = (
        float(np.mean([t for _, t in off.episode_seconds])) if off.episode_seconds else float("nan")
    )
    rec = [t for e, t in on.episode_seconds if e % s.rerun_every == 0]
    plain = [t for e, t in on.episode_seconds if e % s.rerun_every != 0]
    m = max(0.0, float(np.mean(plain)) - t_off) if plain else 0.0  # below the noise: clamp at 0
    c = max(0.0, float(np.mean(rec)) - (t_off + m)) if rec else float("nan")
    projected = (m + c / recipe_every) / t_off if recipe_every else m / t_off
    return Check(
        "tracking" if verdict else f"tracking_every{every}",
        f"5 tracking on vs off, Rerun every {every} (time/step)",
        ratio,
        TRACKING_TARGET if verdict else math.inf,
        "max",
        f"MLflow + Rerun every {s.rerun_every} episodes: +{100 * (ratio - 1):.1f}%; one recording "
        f"~{c:.2f} s, MLflow ~{1e3 * m:.0f} ms/episode (episode {t_off:.2f} s) -> at the recipe's "
        f"rerun_every={recipe_every}: ~+{100 * projected:.1f}%",
        {
            "on": on.summary(),
            "off": off.summary(),
            "rerun_every": every,
            "variant": "se",
            "episodes_timed": episodes - 1,
            "seconds_per_recording": c,
            "mlflow_seconds_per_episode": m,
            "episode_seconds_off": t_off,
            "recipe_rerun_every": recipe_every,
            "projected_overhead_at_recipe_rerun_every": projected,
            **ratio_numbers(on, off),
            "note": "initial_random_steps as in the recipe unless --tiny; one untimed first episode per run; "
            "CPU time is the whole process's (Rerun and MLflow work in their own threads)",
        },
        cpu_ratio=time_ratio(on, off, cpu=True),
    )


def memory_child(capacity: int, demos: str, tiny: bool) -> dict[str, Any]:
    """Fresh process: a paper-setting TD3fD+SE trainer with full buffers, updates, a checkpoint."""
    configure_torch()
    from serlfd_cli.checkpoints import save_checkpoint
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.trainer import Trainer
    from serlfd_cli.variants import get_variant

    def rss() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / GIB

    def vm_hwm() -> (
        float
    ):  # the kernel's peak RSS of this process image (reset by exec, unlike ru_maxrss)
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024 / GIB
        except OSError:
            pass
        return float("nan")

    out: dict[str, Any] = {"rss_after_imports_gib": rss()}
    overrides = [
        "tracking.rerun_every=0",
        "train.initial_random_steps=0",
        f"replay.capacity={capacity}",
        f"senet.success_capacity={capacity}",
        f"senet.failure_capacity={capacity}",
    ]
    if tiny:
        overrides.append("train.pretrain_steps=5")
    recipe = load_recipe(recipe_path(DOMAIN, "td3"), profile="paper", overrides=overrides)
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(recipe, get_variant("se"), SEED, Path(run_dir), demos=demos)
        tr.setup()
        out["rss_after_setup_gib"] = rss()
        # realistic rows: 500 real random-policy steps, tiled with a little noise, 50-step episodes
        env, n_pred = tr.env, len(tr.predicate_names)
        rng = np.random.default_rng(SEED)
        obs, _ = env.reset(seed=SEED)
        real = []
        for _ in range(500):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            obs2, r, term, trunc, _ = env.step(a)
            real.append((obs, a, r, obs2))
            obs = obs2
            if term or trunc:
                obs, _ = env.reset()
        o = np.stack([t[0] for t in real])
        a = np.stack([t[1] for t in real])
        r = np.array([t[2] for t in real], dtype=np.float32)
        o2 = np.stack([t[3] for t in real])
        x, p = o[:, :-n_pred], o[:, -n_pred:]
        x2, p2 = o2[:, :-n_pred], o2[:, -n_pred:]
        T = 50
        t0 = time.perf_counter()
        for buf, protected in (
            (tr.replay, tr.replay.n_demos),
            (tr.success_buf, len(tr.success_buf)),
            (tr.failure_buf, 0),
        ):
            for k in range(math.ceil((capacity - protected) / T)):
                i = (k * T) % (len(r) - T)
                jitter = rng.normal(0, 1e-3, (T, x.shape[1])).astype(np.float32)
                ep = {
                    "x": x[i : i + T] + jitter,
                    "p": p[i : i + T],
                    "a": a[i : i + T],
                    "r": r[i : i + T],
                    "x2": x2[i : i + T] + jitter,
                    "p2": p2[i : i + T],
                }
                if buf is tr.replay:
                    term = np.zeros(T, bool)
                    buf.add_episode(
                        **ep, terminated=term, truncated=np.r_[np.zeros(T - 1, bool), True]
                    )
                else:
                    buf.add_episode(**ep)
        out["fill_seconds"] = time.perf_counter() - t0
        out["buffer_rows"] = {
            "replay": len(tr.replay),
            "success": len(tr.success_buf),
            "failure": len(tr.failure_buf),
        }
        out["buffer_bytes"] = {
            "replay": tr.replay.memory_bytes(),
            "success": tr.success_buf.memory_bytes(),
            "failure": tr.failure_buf.memory_bytes(),
        }
        out["rss_after_fill_gib"] = rss()
        for _ in range(1 if tiny else 3):
            tr.train_episode()
        out["rss_after_updates_gib"] = rss()
        save_checkpoint(tr, Path(run_dir))
        out["checkpoint_bytes"] = (Path(run_dir) / "checkpoint.pt").stat().st_size
        out["rss_after_checkpoint_gib"] = rss()
    out["peak_rss_gib"] = rss()
    out["vm_hwm_gib"] = vm_hwm()
    return out


def run_memory(s: Settings, log) -> Check:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--memory-child",
        "--capacity",
        str(s.capacity),
        "--demos",
        str(s.demos),
    ] + (["--tiny"] if s.tiny else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=str(ROOT))
    if proc.returncode != 0:
        raise RuntimeError(f"memory child failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    peak = data["peak_rss_gib"]
    log(
        "  memory child (GiB): "
        + ", ".join(f"{k[:-4]} {v:.2f}" for k, v in data.items() if k.endswith("gib"))
    )
    return Check(
        "memory",
        f"6 peak RSS, {s.capacity:,}-row buffers (GiB)",
        peak,
        2.0,
        "max",
        f"peak {peak:.2f} GiB (after fill {data['rss_after_fill_gib']:.2f}, checkpoint "
        f"{data['checkpoint_bytes'] / GIB:.2f} GiB on disk)",
        {"memory": data, "capacity": s.capacity},
        unit="GiB",
    )


# --------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------


def git_state() -> dict[str, Any]:
    def git(*args: str) -> str:
        try:
            return subprocess.run(
                ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    return {
        "commit": git("rev-parse", "HEAD") or None,
        "dirty": bool(git("status", "--porcelain", "--untracked-files=no")),
    }


def machine_info() -> dict[str, Any]:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "flush_denormal": True,
        "load_average_start": os.getloadavg(),
    }
    try:
        import stable_baselines3

        info["stable_baselines3"] = stable_baselines3.__version__
    except ImportError:
        info["stable_baselines3"] = None
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--steps", type=int, default=None, help="timed env steps per arm (default 1000; --tiny 40)"
    )
    ap.add_argument(
        "--reps", type=int, default=None, help="interleaved rounds (default 8; --tiny 2)"
    )
    ap.add_argument(
        "--tiny",
        action="store_true",
        help="seconds-long smoke run: tiny budgets, numbers meaningless",
    )
    ap.add_argument(
        "--rerun-every",
        type=int,
        default=None,
        help="tracking arm: record every K-th episode (default 10)",
    )
    ap.add_argument(
        "--capacity", type=int, default=None, help="memory check buffer capacity (default 200000)"
    )
    ap.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)}",
    )
    ap.add_argument(
        "--demos",
        default=None,
        help="demonstration folder (default demos/robot-push, else scripted)",
    )
    ap.add_argument("--out", default=str(ROOT / "results" / "bench.json"))
    ap.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    configure_torch()

    if args.memory_child:
        print(json.dumps(memory_child(args.capacity, args.demos, args.tiny)))
        return 0

    want = {w.strip() for w in args.sections.split(",") if w.strip()}
    unknown = want - set(SECTIONS)
    if unknown:
        ap.error(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")

    def log(msg: str) -> None:
        print(msg, flush=True)

    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="serlfd-bench-") as tmp_name:
        tmp = Path(tmp_name)
        if args.demos:
            demos, demo_note = Path(args.demos), args.demos
        else:
            demos, demo_note = find_or_make_demos(tmp)
        s = Settings(
            steps=args.steps or (40 if args.tiny else 1000),
            reps=args.reps or (2 if args.tiny else 8),
            tiny=args.tiny,
            rerun_every=args.rerun_every or (2 if args.tiny else 10),
            capacity=args.capacity or (5000 if args.tiny else 200_000),
            demos=demos,
            overrides=list(TINY_OVERRIDES) if args.tiny else [],
        )
        info = machine_info()
        log(
            f"serlfd bench on {DOMAIN}: {s.steps} timed env steps per arm in {s.reps} interleaved rounds"
            f"{' (TINY smoke run: numbers are meaningless)' if s.tiny else ''}"
        )
        log(
            f"  machine: {info['cpu']}, {info['cpu_count']} cores, torch {info['torch']}, "
            f"torch threads {info['torch_threads']}, load {info['load_average_start'][0]:.2f}"
        )
        log(
            "  every arm (ours, SB3, floor) runs with torch.set_num_threads(1) and torch.set_flush_denormal(True)"
        )
        log(f"  demonstrations: {demo_note}")

        checks: list[Check] = []
        if "memory" in want:  # first: ru_maxrss of a child starts at the parent's RSS at fork
            log("[6] peak memory with full buffers (fresh subprocess)")
            checks.append(run_memory(s, log))
        if want & {"sb3", "floor", "se"}:
            log("[1-3] training throughput (ours / SB3 / floor / +SE)")
            checks += run_throughput(s, tmp, want, log)
        if "env" in want:
            log("[4] environment step vs raw IK + physics")
            checks.append(run_env(s, log))
        if "tracking" in want:
            from serlfd_cli.recipes import load_recipe, recipe_path

            every = load_recipe(recipe_path(DOMAIN, "td3"), profile="paper").tracking.rerun_every
            every = s.rerun_every * 5 if s.tiny else every
            log(f"[5] tracking on vs off, recording every {every} episodes (the recipe's)")
            checks.append(run_tracking(s, tmp, log, every, verdict=True))
            log(f"[5] tracking on vs off, recording every {s.rerun_every} episodes")
            checks.append(run_tracking(s, tmp, log, s.rerun_every, verdict=False))

    info["load_average_end"] = os.getloadavg()
    total = time.perf_counter() - t_start
    log("")
    log(
        f"{'comparison':<52} {'ratio':>7}   {'(cpu)':>7}  target   (ratio: median over rounds of wall-clock ratios)"
    )
    log("-" * 100)
    for c in sorted(checks, key=lambda c: c.title):
        log(c.line())
    failed = [c.key for c in checks if c.passed is False]
    log(
        f"\n{len(checks) - len(failed)} of {len(checks)} comparisons met their targets (or were skipped); "
        f"total {total:.0f} s"
    )
    report = {
        "domain": DOMAIN,
        "tiny": s.tiny,
        "steps_per_arm": s.steps,
        "reps": s.reps,
        "seed": SEED,
        "settings": {
            "demos": demo_note,
            "overrides": s.overrides,
            "rerun_every": s.rerun_every,
            "memory_capacity": s.capacity,
            "sections": sorted(want),
        },
        "machine": info,
        "git": git_state(),
        "total_seconds": total,
        "sections": {c.key: c.as_json() for c in checks},
        "failed": failed,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=float) + "\n")
    log(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
