"""Algorithm 1 of the paper (SERLfD), top to bottom: the ``Trainer`` of one seed.

1. Initialise the agent, the SE-Net and the buffers D_success, D_failure (SE-Net) and D_RL (agent).
2. Put the demonstrations into D_success and D_RL; pretrain the agent on D_RL (shaping off).
3. Roll out random-policy episodes into D_RL and into D_success / D_failure by outcome.
4. For each episode: update the SE-Net on success vs failure samples; roll out one episode with
   the agent's state augmentation, updating the agent ``updates_per_step`` times per environment
   step on its variant's reward, recomputed with the *current* SE-Net; file the episode into
   D_RL and into D_success or D_failure by its outcome.

``Trainer.__init__`` is step 1, ``setup`` steps 2 and 3, ``train_episode`` one pass of step 4 and
``run`` its loop, which shows every episode to the run's observers (as Stable-Baselines3's
``learn(callback)`` does): what records, logs and checkpoints a run lives outside the algorithm.

The variant (``serlfd_cli.variants``) decides what the agent sees (``explain/agent_state.py``) and which
reward it gets (``explain/rewards.py``), each chosen once as a small object. The parts: what step
1 builds (``parts.py``), how it acts (``policies.py``), one episode in the env (``rollout.py``),
the agent's batch (``batch.py``), the buffers (``buffers.py``). Running it to the end,
checkpointed and tracked, is ``serlfd_cli.grid.train`` (an observer of ``run``): the algorithm
never sees a run folder, and a NaN in an update surfaces as ``NonFinite``.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from gymnasium import spaces

from serlfd_cli.agents import AgentBatch
from serlfd_cli.algorithm.batch import BatchBuilder
from serlfd_cli.algorithm.buffers import Buffers
from serlfd_cli.algorithm.checkpoint_state import TrainerState
from serlfd_cli.algorithm.parts import explanation_probes, learners, run_demos, run_env
from serlfd_cli.algorithm.policies import Policies
from serlfd_cli.algorithm.rollout import Episode, roll_out
from serlfd_cli.algorithm.se_diagnostics import Diagnostics
from serlfd_cli.demos.transitions import STEP_FIELDS, TRANSITION_FIELDS
from serlfd_cli.envs import split_observation
from serlfd_cli.explain.discriminator import ExplosionWatch
from serlfd_cli.recipes import Recipe
from serlfd_cli.seeding import RunRNG
from serlfd_cli.variants import Variant


class NonFinite(Exception):
    """An update produced a NaN or inf: ``key`` became ``value`` at ``when``."""

    def __init__(self, key: str, value: float, when: str):
        super().__init__(f"{key} became {value} at {when}")
        self.key, self.value, self.when = key, value, when


class EpisodeObserver(Protocol):
    """What watches the episodes of step 4: asked before each whether its steps should be
    recorded (u and the frames, for a recording), shown each once it is filed."""

    def wants_recording(self, episode: int) -> bool: ...

    def episode(
        self, trainer: Trainer, episode: int, metrics: dict[str, float], ep: Episode, record: bool
    ) -> None: ...


class Trainer(TrainerState, Diagnostics):
    """Holds everything one seed's run owns (step 1); ``setup`` is steps 2 and 3,
    ``train_episode`` step 4."""

    def __init__(
        self,
        recipe: Recipe,
        variant: Variant,
        seed: int,
        device: str = "cpu",
        demos: str | Path | None = None,
    ):
        self.recipe, self.variant, self.seed = recipe, variant, seed
        self.device = torch.device(device)
        self.rng = RunRNG(seed)
        tc = recipe.train
        self.env, task_options = run_env(recipe)
        self.predicate_names = tuple(self.env.unwrapped.predicate_names)
        probe_obs, _ = self.env.reset(seed=self.rng.env_seed())
        x0, _ = split_observation(probe_obs, len(self.predicate_names))
        self.x_shape, space = tuple(x0.shape), self.env.action_space
        self.discrete = isinstance(space, spaces.Discrete)
        self.agent_state, self.agent, self.reward, self.explainer, self.discriminator = learners(
            recipe, variant, self.x_shape, self.predicate_names, space, self.rng, device
        )
        self.policies = Policies(
            self.agent,
            self.agent_state,
            self.explainer,
            self.discriminator,
            space,
            self.rng,
            device,
        )
        self.demos = run_demos(recipe, demos, task_options)
        a_shape, a_dtype = ((), np.int64) if self.discrete else (tuple(space.shape), np.float32)
        self.buffers = Buffers(
            recipe,
            (self.x_shape, x0.dtype, len(self.predicate_names), a_shape, a_dtype),
            self.rng.np,
            holdout=self.explainer is not None,
            imitation=variant.se_mode == "imitation" or self.discriminator is not None,
            airl=self.discriminator is not None,
            n_demo_steps=sum(len(d.r) for d in self.demos),
        )
        self.replay = self.buffers.replay
        self.batches = BatchBuilder(
            self.replay,
            self.agent,
            self.agent_state,
            self.reward,
            recipe,
            self.x_shape,
            self.device,
            self.explainer,
            self.discriminator,
        )
        self.goal_predicates, self.explanation_pairs, self.probe_x = explanation_probes(
            recipe.domain, self.predicate_names, self.explainer is not None, self.device
        )
        self.scores: deque[float] = deque(maxlen=tc.score_window)
        self.successes: deque[float] = deque(maxlen=tc.score_window)
        self.one_objects: deque[float] = deque(maxlen=tc.score_window)
        self.explosion_watch = ExplosionWatch()
        self.episode = self.env_steps = 0
        self.shaping_on = False

    # ---- collecting ---------------------------------------------------------------------------
    def rollout(
        self, policy: str, record: bool = False, update: bool | None = None, options=None
    ) -> tuple[Episode, dict[str, float]]:
        """One episode with ``policy``; ``update`` interleaves agent updates (default: for
        "agent"). Returns it and the mean of the updates' metrics."""
        update = policy == "agent" if update is None else update
        sums: dict[str, float] = {}
        n_updates = 0

        def after_step() -> None:
            nonlocal n_updates
            self.env_steps += 1
            for _ in range(self.recipe.train.updates_per_step if update else 0):
                for key, value in self.update_agent().items():
                    sums[key] = sums.get(key, 0.0) + value
                n_updates += 1

        ep = roll_out(
            self.env,
            len(self.predicate_names),
            self.policies(policy),
            seed=self.rng.env_seed(),
            options=options,
            after_step=after_step,
            record=self.policies.last_utilities if record else None,
        )
        return ep, {k: v / n_updates for k, v in sums.items()} if n_updates else {}

    # ---- updating -----------------------------------------------------------------------------
    def agent_batch(self, batch_size: int) -> tuple[AgentBatch, np.ndarray]:
        batch, idx, self.last_shaping = self.batches(batch_size, self.shaping_on)
        return batch, idx

    def update_agent(self) -> dict[str, float]:
        batch, idx = self.agent_batch(self.recipe.train.batch_size)
        metrics, priorities = self.agent.update(batch)
        if self.last_shaping is not None:
            metrics["shaping_batch"] = self.last_shaping
        when = (
            f"episode {self.episode + 1}" if self.shaping_on else "pretraining (before episode 1)"
        )
        bad = [(k, v) for k, v in metrics.items() if not np.isfinite(v)]
        if not np.isfinite(priorities).all():
            bad.append(("td_priority", float(priorities[~np.isfinite(priorities)][0])))
        if bad:  # stop here, before the NaN reaches the replay
            raise NonFinite(*bad[0], when)
        self.replay.update_priorities(idx, priorities)
        return metrics

    def update_explainer(self) -> dict[str, float]:
        """The SE-Net's update on its two classes (or SA-GAN-GCL's discriminator's)."""
        if self.explainer is None and self.discriminator is None:
            return {}
        positive, negative = self.buffers.classes
        metrics: dict[str, float] = {}
        cfg = self.recipe.senet
        for _ in range(cfg.updates_per_episode):
            if len(positive) == 0 or len(negative) == 0:
                return {"se_skipped": 1.0}
            pos = self._batch(positive.sample(cfg.batch_size))
            neg = self._batch(negative.sample(cfg.batch_size))
            if self.explainer is not None:
                metrics = self.explainer.update(pos, neg, self._log_q)
            else:
                metrics = self.discriminator.update(pos, neg)
            self.batches.forget()  # optimizer steps do not bump the weights' version counters
        return metrics

    def _batch(self, sample) -> dict[str, torch.Tensor]:
        fields = (*STEP_FIELDS, "terminated", "log_q")
        return {
            k: torch.as_tensor(getattr(sample, k), device=self.device)
            for k in fields
            if getattr(sample, k) is not None
        }

    def _log_q(self, x: torch.Tensor, p: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        u = self.explainer.utilities(x) if self.agent_state.needs_u else None
        return self.agent.log_q(x, self.agent_state(p, u), a)

    # ---- Algorithm 1 ----------------------------------------------------------------------------
    def setup(self) -> None:
        """Steps 2 and 3: demonstrations in, pretraining, random rollouts."""
        tc = self.recipe.train
        for demo in self.demos:
            self.buffers.add_demo({k: getattr(demo, k) for k in TRANSITION_FIELDS})
            self.batches.forget()
        self.shaping_on = False
        for _ in range(tc.pretrain_steps):
            self.update_agent()
        self.shaping_on = True
        steps = 0
        while steps < tc.initial_random_steps:
            ep, _ = self.rollout("random", update=tc.updates_during_random)
            self.file_episode(ep)
            steps += len(ep.r)

    def file_episode(self, ep: Episode) -> None:
        self.buffers.add_episode(ep.arrays(), ep.success, ep.log_q or None)
        self.batches.forget()

    def train_episode(self, record: bool = False) -> tuple[dict[str, float], Episode]:
        """Step 4 for one episode; returns its metrics and the episode."""
        t0, steps0 = time.perf_counter(), self.env_steps
        se_metrics = self.update_explainer()
        ep, agent_metrics = self.rollout("agent", record=record)
        if self.batches.utilities is not None:
            agent_metrics["se_cache_reuse"] = self.batches.utilities.reuse
        self.file_episode(ep)
        self.agent.end_episode()
        self.episode += 1
        self.scores.append(ep.score)
        self.successes.append(float(ep.success))
        outcome: dict[str, float] = {}
        if self.goal_predicates is not None:
            one = float(np.any(np.asarray(ep.p2[-1])[self.goal_predicates] > 0))
            self.one_objects.append(one)
            outcome = {"one_object": one, "one_object_rate_100": float(np.mean(self.one_objects))}
        dt = time.perf_counter() - t0
        return {
            "score": ep.score,
            "score_100": float(np.mean(self.scores)),
            "success": float(ep.success),
            "success_rate_100": float(np.mean(self.successes)),
            **outcome,
            "length": float(len(ep.r)),
            "env_steps": float(self.env_steps),
            "steps_per_second": (self.env_steps - steps0) / dt if dt > 0 else 0.0,
            **agent_metrics,
            **se_metrics,
            **self.diagnostics(),
        }, ep

    def run(self, episodes: int, observers: Sequence[EpisodeObserver] = ()) -> dict[str, float]:
        """Step 4, episode after episode, until ``episodes`` are done (a resumed trainer goes on
        from its own count); returns the last episode's metrics."""
        metrics: dict[str, float] = {}
        while self.episode < episodes:
            episode = self.episode + 1
            record = any(observer.wants_recording(episode) for observer in observers)
            metrics, ep = self.train_episode(record=record)
            for observer in observers:
                observer.episode(self, episode, metrics, ep, record)
        return metrics
