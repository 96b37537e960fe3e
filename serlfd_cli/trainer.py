"""Algorithm 1 of the paper (SERLfD), top to bottom: the ``Trainer`` of one seed.

1. Initialise the agent, the SE-Net and the buffers D_success, D_failure (SE-Net) and D_RL (agent).
2. Put the demonstrations into D_success and D_RL; pretrain the agent on D_RL (shaping off).
3. Roll out random-policy episodes into D_RL and into D_success / D_failure by outcome.
4. Every episode: update the SE-Net on success vs failure samples; roll out one episode with the
   agent, updating it ``updates_per_step`` times per environment step on batches whose states are
   augmented with p (and u) and whose rewards are shaped with the *current* SE-Net; file the episode
   into D_RL and into D_success or D_failure by its outcome.

The variant (``serlfd_cli.variants``) decides what the agent sees (``serlfd_cli.explain.state``)
and which reward it gets (``serlfd_cli.explain.rewards``), each chosen once as a small object.
Running it to the end, checkpointed and tracked, is ``serlfd_cli.train``; this module imports
nothing from ``tracking/`` or ``plots/``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from serlfd_cli.agents import AGENTS, AgentBatch
from serlfd_cli.checkpoints import check_finite
from serlfd_cli.demos import Trajectory, load_demos, replay_in
from serlfd_cli.envs import DOMAINS, make_env, split_observation
from serlfd_cli.envs.fidelity import authors_task_options
from serlfd_cli.errors import SerlfdError
from serlfd_cli.explain.airl import StateActionDiscriminator
from serlfd_cli.explain.discriminator import ExplosionWatch, SelfExplainer
from serlfd_cli.explain.rewards import agent_reward
from serlfd_cli.explain.state import agent_state
from serlfd_cli.explain.utility_cache import ReplayUtilities
from serlfd_cli.precision import apply_precision, has_conv
from serlfd_cli.recipes import Recipe
from serlfd_cli.replay import OutcomeBuffer, PrioritizedReplay
from serlfd_cli.seeding import RunRNG
from serlfd_cli.transitions import STEP_FIELDS, TRANSITION_FIELDS, step_fields
from serlfd_cli.variants import Variant

HELDOUT_CAPACITY = 20_000  # transitions per class kept in the SE-Net's held-out slice
HELDOUT_EVAL = 512  # the newest this many held-out transitions per class are evaluated
SWAPPED_LAYOUT = "yellow_on_L1"  # the demonstrations are all blue_on_L1


# The dtypes an episode's lists become (x and a keep the env's: floats, frames or ints).
EPISODE_DTYPES = dict(p=np.float32, r=np.float32, p2=np.float32, terminated=bool, truncated=bool)


@dataclass
class Episode:
    """One rollout: a list per transition field (``serlfd_cli.transitions``), one item a step."""

    x: list = field(default_factory=list)
    p: list = field(default_factory=list)
    a: list = field(default_factory=list)
    r: list = field(default_factory=list)
    x2: list = field(default_factory=list)
    p2: list = field(default_factory=list)
    terminated: list = field(default_factory=list)
    truncated: list = field(default_factory=list)
    success: bool = False
    frames: list = field(default_factory=list)
    utilities: list = field(default_factory=list)
    shaped: list = field(default_factory=list)
    log_q: list = field(default_factory=list)  # the behaviour's log q of each action (SA-GAN-GCL)

    @property
    def score(self) -> float:
        return float(np.sum(self.r))

    def append(self, **step) -> None:
        """One step: a value for each transition field."""
        for key in TRANSITION_FIELDS:
            getattr(self, key).append(step[key])

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            k: np.asarray(getattr(self, k), dtype=EPISODE_DTYPES.get(k)) for k in TRANSITION_FIELDS
        }


def _demo_arrays(traj: Trajectory) -> dict[str, np.ndarray]:
    return {k: getattr(traj, k) for k in TRANSITION_FIELDS}


class Trainer:
    """Holds everything one seed's run owns; ``run()`` is Algorithm 1."""

    def __init__(
        self,
        recipe: Recipe,
        variant: Variant,
        seed: int,
        run_dir: Path,
        device: str = "cpu",
        demos: str | Path | None = None,
    ):
        self.recipe, self.variant, self.seed, self.run_dir = recipe, variant, seed, Path(run_dir)
        self.device = torch.device(device)
        self.rng = RunRNG(seed)
        tc = recipe.train

        env_kwargs: dict[str, Any] = {}
        if tc.max_episode_steps:
            env_kwargs["max_episode_steps"] = tc.max_episode_steps
        if recipe.tracking.rerun_every:
            env_kwargs["render_mode"] = "rgb_array"
        if tc.env_options:  # the authors' settings of these factors (results/env-fidelity/)
            env_kwargs["task_options"] = authors_task_options(recipe.domain, tc.env_options)
        self.env = make_env(recipe.domain, **env_kwargs)
        self.predicate_names = tuple(self.env.unwrapped.predicate_names)
        n_pred = len(self.predicate_names)
        probe_obs, _ = self.env.reset(seed=self.rng.env_seed())
        x0, _ = split_observation(probe_obs, n_pred)
        self.x_shape, self.x_dtype = tuple(x0.shape), x0.dtype
        self.discrete = isinstance(self.env.action_space, spaces.Discrete)
        a_shape = () if self.discrete else tuple(self.env.action_space.shape)
        a_dtype = np.int64 if self.discrete else np.float32

        self.agent_state = agent_state(variant.state, recipe.senet)
        self.agent = AGENTS[recipe.agent].load("agent")(
            recipe.agent_config,
            self.x_shape,
            self.agent_state.z_dim(n_pred),
            self.env.action_space,
            device,
            self.rng.torch,
        )
        self.reward = agent_reward(variant.reward, recipe.shaping)
        self.explainer = None
        if variant.uses_se:
            self.explainer = SelfExplainer(
                self.x_shape,
                n_pred,
                recipe.senet,
                self.rng.torch,
                mode=variant.se_mode,
                predicate_names=self.predicate_names,
                device=device,
            )

        # SA-GAN-GCL's learned reward r^(s, a) and its discriminator (explain/airl.py)
        self.discriminator = None
        if variant.reward == "airl":
            space = self.env.action_space
            n_actions = int(space.n) if self.discrete else int(np.prod(space.shape))
            self.discriminator = StateActionDiscriminator(
                self.x_shape, n_pred, n_actions, self.discrete, recipe.senet, self.rng.torch, device
            )

        # bf16 where it pays (serlfd_cli.precision): the convolutional nets and the SE-Net
        bf16_nets = [m for m in self.agent._nets.values() if has_conv(m)]
        if self.explainer is not None:
            bf16_nets.append(self.explainer.net)
        if self.discriminator is not None:
            bf16_nets.append(self.discriminator.net)
        apply_precision(tc.precision, bf16_nets, self.device)

        buf = (self.x_shape, self.x_dtype, n_pred, a_shape, a_dtype)
        self.replay = PrioritizedReplay(
            recipe.replay, *buf, rng=self.rng.np, keep_log_q=self.discriminator is not None
        )
        self.success_buf = OutcomeBuffer(recipe.senet.success_capacity, *buf, rng=self.rng.np)
        self.failure_buf = OutcomeBuffer(recipe.senet.failure_capacity, *buf, rng=self.rng.np)
        # The SE-Net's held-out slice: every k-th episode of each class (never sampled).
        self.holdout_every = recipe.senet.holdout_every if self.explainer is not None else 0
        self.heldout = {"success": None, "failure": None}
        if self.holdout_every:
            self.heldout = {
                k: OutcomeBuffer(HELDOUT_CAPACITY, *buf, rng=self.rng.np) for k in self.heldout
            }
        self.filed = {"success": 0, "failure": 0}
        # u of the replay's rows under the current SE-Net (None: every update runs the net anew)
        self.replay_utilities = None
        if self.explainer is not None:
            self.replay_utilities = ReplayUtilities(
                self.replay, self._utilities, list(self.explainer.net.parameters()), self.device
            )
        # The task's true predicates and their distractors (None where the domain names none).
        domain = DOMAINS[recipe.domain]
        keys = domain.explanation_keys
        index = {name: i for i, name in enumerate(self.predicate_names)}
        self.goal_predicates = None if keys is None else [index[t] for t, _ in keys]
        self.explanation_pairs = (
            None if keys is None else [(index[t], index[d]) for t, ds in keys for d in ds]
        )
        self.probe_x = None
        if self.explainer is not None and keys is not None:
            self.probe_x = self._tensor(domain.load("probe_states")(recipe.domain)[0])

        self.demos = load_demos(
            demos if demos is not None else recipe.domain, expected_domain=recipe.domain
        )
        if tc.env_options:  # scored by the env they train in, in an env of their own
            replay_env = make_env(recipe.domain, task_options=env_kwargs["task_options"])
            setting = f"train.env_options {list(tc.env_options)}"
            self.demos = replay_in(replay_env, self.demos, setting)
            replay_env.close()
        n_demo = sum(len(d) for d in self.demos)
        if (
            n_demo >= recipe.replay.capacity
        ):  # the demos are kept for good: the agent needs room too
            raise SerlfdError(
                f"{recipe.replay.capacity} leaves no room beside the {n_demo} demonstration "
                "transitions",
                field="replay.capacity",
            )
        # What the SE-Net tells apart: successes from failures, or (SA-GAN-GCL's discriminator)
        # the demonstrations from the agent's own samples.
        self.agent_buf = self.demo_buf = None
        self.se_classes = (self.success_buf, self.failure_buf)
        if variant.se_mode == "imitation" or self.discriminator is not None:
            # SA-GAN-GCL's absorbing state follows a terminal step; its q is the behaviour's
            airl = self.discriminator is not None
            n_demo_steps = sum(len(d.r) for d in self.demos)
            self.agent_buf = OutcomeBuffer(
                recipe.senet.failure_capacity,
                *buf,
                rng=self.rng.np,
                extra=("terminated", "log_q") if airl else (),
            )
            self.demo_buf = OutcomeBuffer(
                n_demo_steps, *buf, rng=self.rng.np, extra=("terminated",) if airl else ()
            )
            self.se_classes = (self.demo_buf, self.agent_buf)
        self.scores: deque[float] = deque(maxlen=tc.score_window)
        self.successes: deque[float] = deque(maxlen=tc.score_window)
        self.one_objects: deque[float] = deque(maxlen=tc.score_window)
        self.explosion_watch = ExplosionWatch()
        self.episode = 0
        self.env_steps = 0
        self.shaping_on = False

    # ---- state for the agent -------------------------------------------------------------
    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, device=self.device)

    def _utilities(self, x: torch.Tensor) -> torch.Tensor | None:
        """The SE-Net's raw output (N utilities, or 2N + 1 one-hot), without gradient."""
        if self.explainer is None:
            return None
        return self.explainer.utilities(x)

    def act(
        self, x: np.ndarray, p: np.ndarray, explore: bool
    ) -> tuple[np.ndarray | int, np.ndarray | None]:
        u = None
        if self.explainer is not None:
            u = self._utilities(self._tensor(x[None]))[0]
        z = self.agent_state(self._tensor(p[None]), None if u is None else u[None])[0]
        action = self.agent.act(x, z.cpu().numpy(), explore)
        return action, None if u is None else u.cpu().numpy()

    # ---- the agent's batch: augmented states, rewards recomputed with the current SE-Net ---------
    def agent_batch(self, batch_size: int) -> tuple[AgentBatch, np.ndarray]:
        rb = self.replay.sample(batch_size)
        gamma = self.recipe.replay.gamma
        B, n = rb.nidx.shape
        t = self._tensor
        reward = self.reward if self.shaping_on else self.reward.before_shaping
        # the whole window's states only where log q (or the uncached SE-Net) needs them
        x_win = None
        if reward.needs_log_q or (self.explainer is not None and self.replay_utilities is None):
            x_win = t(self.replay.gather("x", rb.nidx.reshape(-1))).reshape(B, n, *self.x_shape)
        p_win = t(self.replay.gather("p", rb.nidx.reshape(-1))).reshape(B, n, -1)
        a_win = t(self.replay.gather("a", rb.nidx.reshape(-1)))
        r_win = t(self.replay.gather("r", rb.nidx.reshape(-1))).reshape(B, n)
        x_last = t(self.replay.gather("x2", rb.nlast))
        p_last = t(self.replay.gather("p2", rb.nlast))
        mask = t(rb.nmask)
        nsteps = t(rb.nsteps).long()
        rows = torch.arange(B, device=self.device)

        # u of every state of the window and of the state after it: window step k goes from
        # state k to state k+1 (or to the state after the window at its last valid step).
        if self.explainer is not None:
            if self.replay_utilities is not None:
                u_win, u_last = self.replay_utilities(("x", rb.nidx.reshape(-1)), ("x2", rb.nlast))
                u_win = u_win.reshape(B, n, -1)
            else:  # the reference: one forward over every state of the windows
                u_all = self._utilities(torch.cat([x_win.reshape(B * n, *self.x_shape), x_last]))
                u_win, u_last = u_all[: B * n].reshape(B, n, -1), u_all[B * n :]
            u_next = torch.cat([u_win[:, 1:], u_last[:, None]], dim=1).clone()
            u_next[rows, nsteps - 1] = u_last
        else:
            u_win = u_next = u_last = None

        p_next = torch.cat([p_win[:, 1:], p_last[:, None]], dim=1).clone()
        p_next[rows, nsteps - 1] = p_last
        r_step = r_win + self.recipe.train.step_cost if self.recipe.train.step_cost else r_win
        h_s = h_next = log_q = rhat = None
        if reward.needs_h:
            h_s, h_next = self.explainer.h(u_win, p_win), self.explainer.h(u_next, p_next)
        if reward.needs_log_q:
            z_win = self.agent_state(p_win, u_win).reshape(B * n, -1)
            x_rows = x_win.reshape(B * n, *self.x_shape)
            if self.discriminator is None:
                log_q = self.agent.log_q(x_rows, z_win, a_win).reshape(B, n)
            else:  # the behaviour's, kept with each agent step (NaN for a demonstration)
                log_q = t(self.replay.gather("log_q", rb.nidx)).reshape(B, n)
                known = torch.isfinite(log_q) & (mask > 0)
                log_q_mean = log_q[known].mean() if bool(known.any()) else log_q.new_zeros(())
                log_q = torch.where(torch.isfinite(log_q), log_q, log_q_mean)
        if reward.needs_rhat:
            rhat = self.discriminator.rhat(x_rows, p_win.reshape(B * n, -1), a_win).reshape(B, n)
        r_step, shaping = reward(r_step, h_s, h_next, log_q, rhat)
        self.last_shaping = None if shaping is None else float((shaping * mask).sum() / mask.sum())

        discounts = gamma ** torch.arange(n, device=self.device, dtype=torch.float32)
        rn = (r_step * mask * discounts).sum(dim=1)
        r1, done1 = r_step[:, 0], t(rb.terminated).float()
        donen = t(self.replay.gather("terminated", rb.nlast)).float()
        gamma_n = gamma ** nsteps.float()
        if self.discriminator is not None:  # a terminal step leads to the absorbing state
            v_absorbing = self.discriminator.absorbing_value(log_q_mean, gamma)
            r1 = r1 + gamma * done1 * v_absorbing
            rn = rn + gamma_n * donen * v_absorbing
        x1 = t(rb.x2)
        z1 = self.agent_state(t(rb.p2), None if u_next is None else u_next[:, 0])
        batch = AgentBatch(
            x=t(rb.x),  # the window's first state
            z=self.agent_state(p_win[:, 0], None if u_win is None else u_win[:, 0]),
            a=t(rb.a),
            r1=r1,
            x1=x1,
            z1=z1,
            done1=done1,
            rn=rn,
            xn=x_last,
            zn=self.agent_state(p_last, u_last),
            donen=donen,
            gamma_n=gamma_n,
            weights=t(rb.weights).float(),
            is_demo=t(rb.is_demo),
        )
        return batch, rb.idx

    def update_agent(self) -> dict[str, float]:
        batch, idx = self.agent_batch(self.recipe.train.batch_size)
        metrics, priorities = self.agent.update(batch)
        if self.last_shaping is not None:
            metrics["shaping_batch"] = self.last_shaping
        # A diverged update stops the run here, naming the loss, before the NaN reaches the replay.
        when = (
            f"episode {self.episode + 1}" if self.shaping_on else "pretraining (before episode 1)"
        )
        check_finite(metrics, self.episode + 1, self.run_dir, when=when)
        if not np.isfinite(priorities).all():
            check_finite(
                {"td_priority": float(priorities[~np.isfinite(priorities)][0])},
                self.episode + 1,
                self.run_dir,
                when=when,
            )
        self.replay.update_priorities(idx, priorities)
        return metrics

    def update_explainer(self) -> dict[str, float]:
        """The SE-Net's update on its two classes (or SA-GAN-GCL's discriminator's)."""
        if self.explainer is None and self.discriminator is None:
            return {}
        positive, negative = self.se_classes
        metrics: dict[str, float] = {}
        cfg = self.recipe.senet
        for _ in range(cfg.updates_per_episode):
            if len(positive) == 0 or len(negative) == 0:
                return {"se_skipped": 1.0}
            pos = self._outcome_batch(positive.sample(cfg.batch_size))
            neg = self._outcome_batch(negative.sample(cfg.batch_size))
            if self.explainer is not None:
                metrics = self.explainer.update(pos, neg, self._log_q)
            else:
                metrics = self.discriminator.update(pos, neg)
            self._utilities_stale()  # optimizer steps do not bump the weights' version counters
        return metrics

    def _utilities_stale(self) -> None:
        """The replay was written or the SE-Net learned: the remembered utilities are stale (an
        in-place edit or a load of the SE-Net's weights the cache notices itself)."""
        if self.replay_utilities is not None:
            self.replay_utilities.forget()

    def _outcome_batch(self, sample) -> dict[str, torch.Tensor]:
        return {
            k: self._tensor(getattr(sample, k))
            for k in (*STEP_FIELDS, "terminated", "log_q")
            if getattr(sample, k) is not None
        }

    def _imitation_rows(
        self, arrays: dict[str, np.ndarray], log_q: list | None = None
    ) -> dict[str, np.ndarray]:
        """What SA-GAN-GCL's demonstration (no log q) and agent buffers keep of an episode."""
        rows = step_fields(arrays)
        if self.discriminator is not None:
            rows["terminated"] = arrays["terminated"]
            if log_q is not None:
                rows["log_q"] = np.asarray(log_q, np.float32)
        return rows

    def _log_q(self, x: torch.Tensor, p: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        u = self._utilities(x) if self.agent_state.needs_u else None
        return self.agent.log_q(x, self.agent_state(p, u), a)

    def _behaviour_log_q(self, policy: str, x: np.ndarray, p: np.ndarray, action) -> float:
        """log q of the action just chosen, under the policy that chose it (SA-GAN-GCL's q)."""
        space = self.env.action_space
        if policy == "greedy":  # no draw: an evaluation, never filed
            return math.nan
        if policy == "random":  # uniform over the actions, or over [-1, 1] per dimension
            if self.discrete:
                return -math.log(space.n)
            return -math.log(2.0) * int(np.prod(space.shape))
        z = self.agent_state(self._tensor(p[None]), None)
        a = self._tensor(np.asarray(action)[None])
        return float(self.agent.behaviour_log_density(self._tensor(x[None]), z, a)[0])

    # ---- rollouts -------------------------------------------------------------------------
    def rollout(
        self,
        policy: str,
        record: bool = False,
        update: bool | None = None,
        options: dict | None = None,
    ) -> tuple[Episode, dict[str, float]]:
        """One episode. policy: "random", "agent" (with exploration) or "greedy" (without).

        ``update`` interleaves agent updates (default: for "agent"). ``record`` keeps the frames,
        predicates, utilities and shaped rewards of every state for the Rerun recording and the
        explanation figure. ``options`` go to the env's reset (``colour_layout``).
        """
        n_pred = len(self.predicate_names)
        update = policy == "agent" if update is None else update
        obs, info = self.env.reset(seed=self.rng.env_seed(), options=options)
        x, p = split_observation(obs, n_pred)
        ep = Episode()
        sums: dict[str, float] = {}
        n_updates = 0
        while True:
            if policy == "random":
                if self.discrete:
                    action = int(self.rng.np.integers(self.env.action_space.n))
                else:
                    action = self.rng.np.uniform(-1.0, 1.0, self.env.action_space.shape).astype(
                        np.float32
                    )
                u = None
            else:
                action, u = self.act(x, p, explore=policy == "agent")
            if self.discriminator is not None:
                ep.log_q.append(self._behaviour_log_q(policy, x, p, action))
            if record:
                ep.frames.append(self.env.render())
                ep.utilities.append(u)
            obs, reward, terminated, truncated, info = self.env.step(action)
            x2, p2 = split_observation(obs, n_pred)
            ep.append(
                x=x,
                p=p,
                a=action,
                r=float(reward),
                x2=x2,
                p2=p2,
                terminated=bool(terminated),
                truncated=bool(truncated),
            )
            self.env_steps += 1
            if update:
                for _ in range(self.recipe.train.updates_per_step):
                    for key, value in self.update_agent().items():
                        sums[key] = sums.get(key, 0.0) + value
                    n_updates += 1
            x, p = x2, p2
            if terminated or truncated:
                ep.success = bool(info.get("is_success", False))
                break
        if record:
            ep.frames.append(self.env.render())
            ep.utilities.append(
                None if self.explainer is None else self.act(x, p, explore=False)[1]
            )
        return ep, {k: v / n_updates for k, v in sums.items()} if n_updates else {}

    def shaped_rewards(self, ep: Episode) -> np.ndarray | None:
        """The shaping the agent would get for this episode's steps under the current SE-Net."""
        if self.explainer is None or self.reward.shaping is None:
            return None
        u = torch.as_tensor(np.stack(ep.utilities))
        p = torch.as_tensor(np.concatenate([np.asarray(ep.p), np.asarray(ep.p2[-1:])]))
        h = self.explainer.h(u, p)
        return self.reward(torch.as_tensor(ep.r), h[:-1], h[1:])[0].numpy()

    def file_episode(self, ep: Episode) -> None:
        arrays = ep.arrays()
        log_q = ep.log_q if self.discriminator is not None else None
        self.replay.add_episode(**arrays, log_q=log_q)
        self._utilities_stale()
        outcome = step_fields(arrays)
        self.file_outcome(ep.success, outcome)
        if self.agent_buf is not None:
            self.agent_buf.add_episode(**self._imitation_rows(arrays, log_q))

    def file_outcome(self, success: bool, outcome: dict[str, np.ndarray]) -> None:
        """Into D_success or D_failure, or every ``holdout_every``-th of each into its held-out slice."""
        key = "success" if success else "failure"
        count, self.filed[key] = self.filed[key], self.filed[key] + 1
        k = self.holdout_every
        if k and count % k == k - 1:
            self.heldout[key].add_episode(**outcome)
        else:
            (self.success_buf if success else self.failure_buf).add_episode(**outcome)

    # ---- checkpoints ------------------------------------------------------------------------
    def buffers(self) -> dict[str, PrioritizedReplay | OutcomeBuffer | None]:
        return {
            "replay": self.replay,
            "success": self.success_buf,
            "failure": self.failure_buf,
            "agent_samples": self.agent_buf,
            "demo_samples": self.demo_buf,
            "heldout_success": self.heldout["success"],
            "heldout_failure": self.heldout["failure"],
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs to continue exactly as an uninterrupted one."""
        return {
            "episode": self.episode,
            "env_steps": self.env_steps,
            "scores": list(self.scores),
            "successes": list(self.successes),
            "one_objects": list(self.one_objects),
            "filed": dict(self.filed),
            "shaping_on": self.shaping_on,
            "rng": self.rng.state(),
            "agent": self.agent.state_dict(),
            "explainer": None if self.explainer is None else self.explainer.state_dict(),
            "discriminator": None
            if self.discriminator is None
            else self.discriminator.state_dict(),
            "buffers": {
                k: None if b is None else b.state_dict() for k, b in self.buffers().items()
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.episode, self.env_steps = int(state["episode"]), int(state["env_steps"])
        self.scores.extend(state["scores"])
        self.successes.extend(state["successes"])
        self.one_objects.extend(state.get("one_objects", []))
        self.filed.update(state.get("filed", {}))
        self.shaping_on = bool(state["shaping_on"])
        self.rng.load_state(state["rng"])
        self.agent.load_state_dict(state["agent"])
        if self.explainer is not None:
            self.explainer.load_state_dict(state["explainer"])
        if self.discriminator is not None:
            self.discriminator.load_state_dict(state["discriminator"])
        for key, buf in self.buffers().items():
            if buf is not None and state["buffers"].get(key) is not None:
                buf.load_state_dict(state["buffers"][key])
        self._utilities_stale()

    # ---- Algorithm 1 ----------------------------------------------------------------------
    def setup(self) -> None:
        """Steps 2 and 3: demonstrations in, pretraining, random rollouts."""
        tc = self.recipe.train
        for demo in self.demos:
            arrays = _demo_arrays(demo)
            self.replay.add_demos(**arrays)
            self._utilities_stale()
            outcome = step_fields(arrays)
            self.file_outcome(True, outcome)
            if self.demo_buf is not None:
                self.demo_buf.add_episode(**self._imitation_rows(arrays))

        self.shaping_on = False
        for _ in range(tc.pretrain_steps):
            self.update_agent()
        self.shaping_on = True

        steps = 0
        while steps < tc.initial_random_steps:
            ep, _ = self.rollout("random", update=tc.updates_during_random)
            self.file_episode(ep)
            steps += len(ep.r)

    def train_episode(self, record: bool = False) -> tuple[dict[str, float], Episode]:
        """Step 4 for one episode; returns its metrics and the episode."""
        t0 = time.perf_counter()
        steps0 = self.env_steps
        se_metrics = self.update_explainer()
        ep, agent_metrics = self.rollout("agent", record=record)
        if self.replay_utilities is not None:
            agent_metrics["se_cache_reuse"] = self.replay_utilities.reuse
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

    def diagnostics(self) -> dict[str, float]:
        """The SE-Net on data it never trained on: the newest ``HELDOUT_EVAL`` held-out
        transitions of each class (no random draw), and the explanation accuracy on the fixed
        probe states."""
        if self.explainer is None:
            return {}
        out: dict[str, float] = {}
        held = self.heldout
        if held["success"] is not None and len(held["success"]) and len(held["failure"]):
            pos, neg = held["success"].newest(HELDOUT_EVAL), held["failure"].newest(HELDOUT_EVAL)
            out.update(
                self.explainer.evaluate(
                    self._outcome_batch(pos),
                    self._outcome_batch(neg),
                    self._log_q,
                    self.reward.shaping,
                )
            )
        if self.probe_x is not None:
            signed, by_abs = self.explainer.explanation_accuracy(
                self.probe_x, self.explanation_pairs
            )
            out["se_explanation_accuracy"], out["se_explanation_accuracy_abs"] = signed, by_abs
        return out

    def swapped_layout_episode(self) -> Episode | None:
        """One greedy episode, recorded, in the colour layout the demonstrations never show (the
        explanation figures' test); None outside the robot domains, without an SE-Net, or when
        the env renders no frames (``tracking.rerun_every = 0``)."""
        if self.explainer is None or self.goal_predicates is None or self.env.render_mode is None:
            return None
        if SWAPPED_LAYOUT not in DOMAINS[self.recipe.domain].colour_layouts:
            return None
        steps = self.env_steps  # an evaluation, not training: the step count stays
        ep, _ = self.rollout("greedy", record=True, options={"colour_layout": SWAPPED_LAYOUT})
        self.env_steps = steps
        return ep
