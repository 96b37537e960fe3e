"""Algorithm 1 of the paper (SERLfD), top to bottom.

1. Initialise the agent, the SE-Net and the buffers D_success, D_failure (SE-Net) and D_RL (agent).
2. Put the demonstrations into D_success and D_RL; pretrain the agent on D_RL (shaping off).
3. Roll out random-policy episodes into D_RL and into D_success / D_failure by outcome.
4. Every episode: update the SE-Net on success vs failure samples; roll out one episode with the
   agent, updating it ``updates_per_step`` times per environment step on batches whose states are
   augmented with p (and u) and whose rewards are shaped with the *current* SE-Net; file the episode
   into D_RL and into D_success or D_failure by its outcome.

The variant (``serlfd_cli.variants``) decides what the agent sees and which reward it gets.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from serlfd_cli.agents import AGENTS, AgentBatch
from serlfd_cli.demos import Trajectory, load_demos
from serlfd_cli.envs import DOMAINS, make_env, split_observation
from serlfd_cli.errors import SerlfdError
from serlfd_cli.explain.discriminator import ExplosionWatch, SelfExplainer
from serlfd_cli.explain.rewards import agent_reward
from serlfd_cli.recipes import Recipe
from serlfd_cli.replay import OutcomeBuffer, PrioritizedReplay
from serlfd_cli.seeding import RunRNG
from serlfd_cli.tracking import RECIPE_DIGEST_TAG, RERUN_PATH_TAG, RUN_DIR_TAG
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
        self.env = make_env(recipe.domain, **env_kwargs)
        self.predicate_names = tuple(self.env.unwrapped.predicate_names)
        n_pred = len(self.predicate_names)
        probe_obs, _ = self.env.reset(seed=self.rng.env_seed())
        x0, _ = split_observation(probe_obs, n_pred)
        self.x_shape, self.x_dtype = tuple(x0.shape), x0.dtype
        self.discrete = isinstance(self.env.action_space, spaces.Discrete)
        a_shape = () if self.discrete else tuple(self.env.action_space.shape)
        a_dtype = np.int64 if self.discrete else np.float32

        z_dim = n_pred * (2 if variant.utilities_in_state else 1)
        self.agent = AGENTS[recipe.agent].agent(
            recipe.agent_config, self.x_shape, z_dim, self.env.action_space, device, self.rng.torch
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

        buf = (self.x_shape, self.x_dtype, n_pred, a_shape, a_dtype)
        self.replay = PrioritizedReplay(recipe.replay, *buf, rng=self.rng.np)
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
        if variant.se_mode == "imitation":
            self.agent_buf = OutcomeBuffer(recipe.senet.failure_capacity, *buf, rng=self.rng.np)
            self.demo_buf = OutcomeBuffer(sum(len(d.r) for d in self.demos), *buf, rng=self.rng.np)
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

    def _z(self, p: torch.Tensor, u: torch.Tensor | None) -> torch.Tensor:
        """The agent's extra state: ``p``, or ``[p, u]`` with ``u`` as ``senet.u_in_state`` says."""
        if self.variant.utilities_in_state:
            return torch.cat([p, self.explainer.state_utilities(u, p)], dim=-1)
        return p

    def act(
        self, x: np.ndarray, p: np.ndarray, explore: bool
    ) -> tuple[np.ndarray | int, np.ndarray | None]:
        u = None
        if self.explainer is not None:
            u = self._utilities(self._tensor(x[None]))[0]
        z = self._z(self._tensor(p[None]), None if u is None else u[None])[0]
        action = self.agent.act(x, z.cpu().numpy(), explore)
        return action, None if u is None else u.cpu().numpy()

    # ---- the agent's batch: augmented states, rewards recomputed with the current SE-Net ---------
    def agent_batch(self, batch_size: int) -> tuple[AgentBatch, np.ndarray]:
        rb = self.replay.sample(batch_size)
        gamma = self.recipe.replay.gamma
        B, n = rb.nidx.shape
        t = self._tensor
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
            u_all = self._utilities(torch.cat([x_win.reshape(B * n, *self.x_shape), x_last]))
            u_win, u_last = u_all[: B * n].reshape(B, n, -1), u_all[B * n :]
            u_next = torch.cat([u_win[:, 1:], u_last[:, None]], dim=1).clone()
            u_next[rows, nsteps - 1] = u_last
        else:
            u_win = u_next = u_last = None

        p_next = torch.cat([p_win[:, 1:], p_last[:, None]], dim=1).clone()
        p_next[rows, nsteps - 1] = p_last
        r_step = r_win + self.recipe.train.step_cost if self.recipe.train.step_cost else r_win
        reward = self.reward if self.shaping_on else self.reward.before_shaping
        h_s = h_next = log_q = None
        if reward.needs_h:
            h_s, h_next = self.explainer.h(u_win, p_win), self.explainer.h(u_next, p_next)
        if reward.needs_log_q:
            z_win = self._z(p_win, u_win).reshape(B * n, -1)
            log_q = self.agent.log_q(x_win.reshape(B * n, *self.x_shape), z_win, a_win).reshape(
                B, n
            )
        r_step, shaping = reward(r_step, h_s, h_next, log_q)
        self.last_shaping = None if shaping is None else float((shaping * mask).sum() / mask.sum())

        discounts = gamma ** torch.arange(n, device=self.device, dtype=torch.float32)
        rn = (r_step * mask * discounts).sum(dim=1)
        x1 = t(rb.x2)
        z1 = self._z(t(rb.p2), None if u_next is None else u_next[:, 0])
        batch = AgentBatch(
            x=x_win[:, 0],
            z=self._z(p_win[:, 0], None if u_win is None else u_win[:, 0]),
            a=t(rb.a),
            r1=r_step[:, 0],
            x1=x1,
            z1=z1,
            done1=t(rb.terminated).float(),
            rn=rn,
            xn=x_last,
            zn=self._z(p_last, u_last),
            donen=t(self.replay.gather("terminated", rb.nlast)).float(),
            gamma_n=gamma ** nsteps.float(),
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
        if self.explainer is None:
            return {}
        positive, negative = self.se_classes
        metrics: dict[str, float] = {}
        cfg = self.recipe.senet
        for _ in range(cfg.updates_per_episode):
            if len(positive) == 0 or len(negative) == 0:
                return {"se_skipped": 1.0}
            pos = self._outcome_batch(positive.sample(cfg.batch_size))
            neg = self._outcome_batch(negative.sample(cfg.batch_size))
            metrics = self.explainer.update(pos, neg, self._log_q)
        return metrics

    def _outcome_batch(self, sample) -> dict[str, torch.Tensor]:
        return {k: self._tensor(getattr(sample, k)) for k in STEP_FIELDS}

    def _log_q(self, x: torch.Tensor, p: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        u = self._utilities(x) if self.variant.utilities_in_state else None
        return self.agent.log_q(x, self._z(p, u), a)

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
        self.replay.add_episode(**arrays)
        outcome = step_fields(arrays)
        self.file_outcome(ep.success, outcome)
        if self.agent_buf is not None:
            self.agent_buf.add_episode(**outcome)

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
        for key, buf in self.buffers().items():
            if buf is not None and state["buffers"].get(key) is not None:
                buf.load_state_dict(state["buffers"][key])

    # ---- Algorithm 1 ----------------------------------------------------------------------
    def setup(self) -> None:
        """Steps 2 and 3: demonstrations in, pretraining, random rollouts."""
        tc = self.recipe.train
        for demo in self.demos:
            arrays = _demo_arrays(demo)
            self.replay.add_demos(**arrays)
            outcome = step_fields(arrays)
            self.file_outcome(True, outcome)
            if self.demo_buf is not None:
                self.demo_buf.add_episode(**outcome)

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


CHECKPOINT, PREVIOUS_CHECKPOINT, RUN_INFO = "checkpoint.pt", "checkpoint.prev.pt", "run.json"


def save_checkpoint(trainer: Trainer, run_dir: Path) -> Path:
    """Write the trainer's state atomically; the previous checkpoint is kept as a fallback."""
    path, previous, tmp = (
        run_dir / CHECKPOINT,
        run_dir / PREVIOUS_CHECKPOINT,
        run_dir / (CHECKPOINT + ".tmp"),
    )
    with tmp.open("wb") as fh:
        torch.save(trainer.state_dict(), fh)
        fh.flush()
        os.fsync(fh.fileno())
    if path.exists():
        os.replace(path, previous)
    os.replace(tmp, path)
    return path


def load_checkpoint(run_dir: Path) -> tuple[dict[str, Any], Path]:
    """The newest readable checkpoint of a run folder; a corrupt one falls back to the previous.

    Raises SerlfdError naming every file tried when none is usable: a run never silently
    restarts from scratch.
    """
    problems = []
    for name in (CHECKPOINT, PREVIOUS_CHECKPOINT):
        path = run_dir / name
        if not path.exists():
            problems.append(f"{name}: missing")
            continue
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
            if not isinstance(state, dict) or "episode" not in state:
                raise ValueError("not a serlfd checkpoint")
            if problems:
                warnings.warn(
                    f"{run_dir / CHECKPOINT} unusable ({problems[-1]}); resuming from {path}",
                    stacklevel=2,
                )
            return state, path
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, not raised
            problems.append(
                f"{name}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            )
    raise SerlfdError(f"no usable checkpoint to resume from ({'; '.join(problems)})", path=run_dir)


def check_finite(
    metrics: dict[str, float], episode: int, run_dir: Path, when: str | None = None
) -> None:
    """A NaN or inf loss stops the run, naming the loss and the episode (or ``when``)."""
    for key, value in metrics.items():
        if not np.isfinite(value):
            kept = (
                f"last good checkpoint kept in {run_dir}"
                if (Path(run_dir) / CHECKPOINT).exists()
                else f"no checkpoint was written yet in {run_dir}"
            )
            raise SerlfdError(
                f"{key} became {value} at {when or f'episode {episode}'}; stopped, {kept}",
                field=key,
            )


def check_writable(folder: Path) -> None:
    """Fail before training when the results folder cannot be written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = (
            folder / f".write-probe-{os.getpid()}-{threading.get_ident()}"
        )  # grids probe at once
        probe.write_bytes(b"0" * 4096)
        probe.unlink()
    except OSError as exc:
        raise SerlfdError(
            f"cannot write the results folder ({exc.strerror or exc})", path=folder
        ) from None


def train(
    recipe: Recipe,
    variant: Variant,
    seed: int,
    run_dir: Path,
    *,
    profile: str = "custom",
    device: str = "cpu",
    tracker=None,
    parent_run_id: str | None = None,
    resume: bool = False,
    demos: str | Path | None = None,
    progress=None,
    label: str | None = None,
) -> dict[str, float]:
    """Algorithm 1 for one seed, tracked. Returns the summary of the run.

    ``tracker``: an ``MlflowTracker`` (or None: nothing is logged). ``label``: the group the run
    is compared in (default: the variant's name; e.g. ``se-frozen`` for a configuration of it).
    ``demos``: a folder of demonstrations (default ``demos/<domain>``). ``resume``: continue from the
    run folder's checkpoint; episodes already in the tracker are rerun but not logged again, so
    the history has neither gaps nor duplicates and equals an uninterrupted run.
    """
    run_dir = Path(run_dir)
    check_writable(run_dir)
    tc, trk = recipe.train, recipe.tracking
    logged_upto = 0
    if resume:
        info = json.loads((run_dir / RUN_INFO).read_text())
        trainer = Trainer(recipe, variant, seed, run_dir, device=device, demos=info.get("demos"))
        state, _ = load_checkpoint(run_dir)
        trainer.load_state_dict(state)
        if tracker is not None:
            logged_upto = tracker.resume(info["run_id"])
    else:
        trainer = Trainer(recipe, variant, seed, run_dir, device=device, demos=demos)
        run_id = None
        if tracker is not None:
            run_id = tracker.start(
                recipe, variant.name, seed, profile, parent_run_id=parent_run_id, label=label
            )
            tracker.set_tags(
                {RUN_DIR_TAG: str(run_dir.resolve()), RECIPE_DIGEST_TAG: recipe.digest()}
            )
        (run_dir / RUN_INFO).write_text(
            json.dumps(
                {
                    "run_id": run_id,
                    "variant": variant.name,
                    "label": label or variant.name,
                    "seed": seed,
                    "profile": profile,
                    "demos": None if demos is None else str(Path(demos).resolve()),
                    "recipe": recipe.model_dump(mode="json"),
                },
                indent=2,
            )
        )
        try:
            trainer.setup()
            save_checkpoint(trainer, run_dir)
        except BaseException as exc:  # a run that fails before its first episode still ends
            if tracker is not None and tracker.run_id is not None:
                tracker.set_terminated("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED")
            raise

    recorder = None
    if trk.rerun_every:
        from serlfd_cli.tracking.rerun import RerunRecorder

        segment = f"recording.from{trainer.episode:06d}.rrd"
        recorder = RerunRecorder(
            run_dir / segment,
            f"serlfd-{recipe.domain}",
            trainer.predicate_names,
            recording_id=tracker.run_id if tracker is not None else None,
        )
        if tracker is not None:
            tracker.set_tags({RERUN_PATH_TAG: str((run_dir / segment).resolve())})

    t0 = time.perf_counter()
    metrics: dict[str, float] = {}
    status = "FAILED"
    try:
        while trainer.episode < tc.episodes:
            episode = trainer.episode + 1
            fresh = episode > logged_upto
            record = bool(recorder is not None and fresh and episode % trk.rerun_every == 0)
            metrics, ep = trainer.train_episode(record=record)
            check_finite(metrics, episode, run_dir)
            alarm = trainer.explosion_watch.check(episode, metrics)
            if alarm is not None:
                print(f"{run_dir.name}: {alarm}", file=sys.stderr, flush=True)
            if tracker is not None and fresh:
                tracker.log_episode(episode, metrics)
            if recorder is not None and fresh:
                recorder.log_diagnostics(episode, diagnostic_metrics(metrics))
            if record:
                log_recorded_episode(trainer, ep, episode, recorder, tracker, run_dir)
            if tracker is not None and episode % trk.log_every == 0:
                tracker.flush()
            if trk.checkpoint_every and episode % trk.checkpoint_every == 0:
                if tracker is not None:
                    tracker.flush()  # metrics first: a resumed run never has a gap
                save_checkpoint(trainer, run_dir)
            if progress is not None:
                progress(episode, metrics)
        if tracker is not None:
            tracker.flush()
        save_checkpoint(trainer, run_dir)
        if tracker is not None:
            weights = run_dir / "weights.pt"
            torch.save(
                {
                    "agent": trainer.agent.state_dict(),
                    "explainer": None
                    if trainer.explainer is None
                    else trainer.explainer.state_dict(),
                },
                weights,
            )
            tracker.log_artifact(weights, "checkpoints")
            swapped = trainer.swapped_layout_episode()
            if swapped is not None:
                log_explanation(trainer, swapped, trainer.episode, tracker, run_dir, swapped=True)
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        if recorder is not None:
            recorder.close()
        if tracker is not None and tracker.run_id is not None:
            tracker.set_terminated(status)
    return {
        "episodes": trainer.episode,
        "score_100": metrics.get(
            "score_100", float(np.mean(trainer.scores)) if trainer.scores else float("nan")
        ),
        "success_rate_100": metrics.get("success_rate_100", float("nan")),
        "env_steps": trainer.env_steps,
        "wall_seconds": time.perf_counter() - t0,
        "run_dir": str(run_dir),
    }


def log_recorded_episode(
    trainer: Trainer, ep: Episode, episode: int, recorder, tracker, run_dir: Path
) -> None:
    """Every K-th episode: the Rerun recording and the explanation record (an MLflow artifact)."""
    p_states = np.concatenate([np.asarray(ep.p), np.asarray(ep.p2[-1:])])
    rewards = np.concatenate([[0.0], np.asarray(ep.r, dtype=np.float64)])
    shaped = trainer.shaped_rewards(ep)
    shaped_at = None if shaped is None else np.concatenate([[0.0], shaped])
    utilities = explained_utilities(trainer, ep)
    for t, frame in enumerate(ep.frames):
        u = None if utilities is None else utilities[t]
        recorder.log_step(
            episode,
            t,
            frame,
            p_states[t],
            u,
            float(rewards[t]),
            None if shaped_at is None else float(shaped_at[t]),
        )
    if trainer.explainer is None or tracker is None:
        return
    log_explanation(trainer, ep, episode, tracker, run_dir)


def explained_utilities(trainer: Trainer, ep: Episode) -> np.ndarray | None:
    """Per state, one utility per predicate as the figures show it (``SelfExplainer.per_predicate``)."""
    if trainer.explainer is None:
        return None
    raw = torch.as_tensor(np.stack(ep.utilities))
    return trainer.explainer.per_predicate(raw).numpy()


def log_explanation(
    trainer: Trainer, ep: Episode, episode: int, tracker, run_dir: Path, swapped: bool = False
) -> None:
    """The explanation record of a recorded episode, as an MLflow artifact (``explain/``)."""
    from serlfd_cli.plots.explain import artifact_path, save_explanation

    name = artifact_path(episode, swapped=swapped)
    layout = getattr(trainer.env.unwrapped, "colour_layout", None)
    layout = {"layout": str(layout)} if layout else {}
    path = run_dir / name
    path.parent.mkdir(parents=True, exist_ok=True)
    save_explanation(
        path,
        np.stack(ep.frames),
        np.concatenate([np.asarray(ep.p), np.asarray(ep.p2[-1:])]),
        explained_utilities(trainer, ep),
        trainer.predicate_names,
        rewards=np.concatenate([[0.0], np.asarray(ep.r, dtype=np.float64)]),
        domain=trainer.recipe.domain,
        agent=trainer.recipe.agent,
        variant=trainer.variant.name,
        seed=trainer.seed,
        episode=episode,
        **layout,
    )
    tracker.log_artifact(path, str(Path(name).parent))


DIAGNOSTIC_PREFIXES = (
    "se_heldout",
    "se_delta_h",
    "se_logit_r",
    "se_explanation",
    "se_u_abs",
    "shaping",
)


def diagnostic_metrics(metrics: dict[str, float]) -> dict[str, float]:
    """The metrics the Rerun recording gets every episode: outcomes and the SE-Net's diagnostics."""
    keep = {"score_100", "success_rate_100", "one_object_rate_100"}
    return {k: v for k, v in metrics.items() if k in keep or k.startswith(DIAGNOSTIC_PREFIXES)}
