"""Step 1 of Algorithm 1, in parts: the env, the agent and its learners, the demonstrations, the
explanation probes. Each function builds one thing from the recipe; ``Trainer.__init__`` calls
them in the order that fixes every draw from the run's generators (the env's probe reset, then
the agent's weights, then the SE-Net's, then SA-GAN-GCL's)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from serlfd_cli.agents import AGENTS
from serlfd_cli.algorithm.precision import apply_precision, has_conv
from serlfd_cli.demos.format import Trajectory, load_demos, replay_in
from serlfd_cli.envs import DOMAINS, make_env
from serlfd_cli.envs.fidelity import authors_task_options
from serlfd_cli.errors import SerlfdError
from serlfd_cli.explain.agent_state import agent_state
from serlfd_cli.explain.airl import StateActionDiscriminator
from serlfd_cli.explain.discriminator import SelfExplainer
from serlfd_cli.explain.rewards import agent_reward
from serlfd_cli.recipes import Recipe
from serlfd_cli.seeding import RunRNG
from serlfd_cli.variants import Variant


def run_env(recipe: Recipe) -> tuple[Any, dict | None]:
    """The run's env, and the authors' task options it was built with (``train.env_options``)."""
    tc, kwargs = recipe.train, {}
    if tc.max_episode_steps:
        kwargs["max_episode_steps"] = tc.max_episode_steps
    if recipe.tracking.rerun_every:
        kwargs["render_mode"] = "rgb_array"
    if tc.env_options:  # the authors' settings of these factors (results/env-fidelity/)
        kwargs["task_options"] = authors_task_options(recipe.domain, tc.env_options)
    return make_env(recipe.domain, **kwargs), kwargs.get("task_options")


def learners(
    recipe: Recipe,
    variant: Variant,
    x_shape: tuple[int, ...],
    predicate_names: tuple[str, ...],
    space: Any,
    rng: RunRNG,
    device: str,
) -> tuple[Any, Any, Any, SelfExplainer | None, StateActionDiscriminator | None]:
    """(the agent's state augmentation, the agent, its reward, the SE-Net or None, SA-GAN-GCL's
    discriminator or None), bf16 applied where it pays (``serlfd_cli.algorithm.precision``)."""
    n_pred = len(predicate_names)
    augment = agent_state(variant.state, recipe.senet)
    agent = AGENTS[recipe.agent].load("agent")(
        recipe.agent_config, x_shape, augment.z_dim(n_pred), space, device, rng.torch
    )
    explainer = discriminator = None
    if variant.uses_se:
        explainer = SelfExplainer(
            x_shape,
            n_pred,
            recipe.senet,
            rng.torch,
            mode=variant.se_mode,
            predicate_names=predicate_names,
            device=device,
        )
    reward = agent_reward(variant.reward, recipe.shaping)
    if reward.needs_rhat:  # SA-GAN-GCL's learned reward r^(s, a) (explain/airl.py)
        discrete = isinstance(space, spaces.Discrete)
        n_actions = int(space.n) if discrete else int(np.prod(space.shape))
        discriminator = StateActionDiscriminator(
            x_shape, n_pred, n_actions, discrete, recipe.senet, rng.torch, device
        )
    nets = [m for m in agent._nets.values() if has_conv(m)]  # the convolutions and the SE-Net
    nets += [m.net for m in (explainer, discriminator) if m is not None]
    apply_precision(recipe.train.precision, nets, torch.device(device))
    return augment, agent, reward, explainer, discriminator


def run_demos(
    recipe: Recipe, demos: str | Path | None, task_options: dict | None
) -> list[Trajectory]:
    """The demonstrations (``demos/<domain>`` unless given), replayed in the authors' settings
    when the run trains in them; refused when they leave the agent no room in the replay."""
    trajectories = load_demos(
        demos if demos is not None else recipe.domain, expected_domain=recipe.domain
    )
    if recipe.train.env_options:  # scored by the env they train in, in an env of their own
        replay_env = make_env(recipe.domain, task_options=task_options)
        setting = f"train.env_options {list(recipe.train.env_options)}"
        trajectories = replay_in(replay_env, trajectories, setting)
        replay_env.close()
    n_demo = sum(len(d) for d in trajectories)
    if n_demo >= recipe.replay.capacity:  # the demos are kept for good: the agent needs room
        raise SerlfdError(
            f"{recipe.replay.capacity} leaves no room beside the {n_demo} demonstration "
            "transitions",
            field="replay.capacity",
        )
    return trajectories


def explanation_probes(name: str, predicate_names: tuple[str, ...], probe: bool, device):
    """(the task's true predicates, (true, distractor) pairs, the probe states or None); the
    first two are None where the domain names no explanation."""
    domain = DOMAINS[name]
    keys = domain.explanation_keys
    if keys is None:
        return None, None, None
    index = {name: i for i, name in enumerate(predicate_names)}
    goal = [index[t] for t, _ in keys]
    pairs = [(index[t], index[d]) for t, ds in keys for d in ds]
    x = None
    if probe:
        x = torch.as_tensor(domain.load("probe_states")(name)[0], device=device)
    return goal, pairs, x
