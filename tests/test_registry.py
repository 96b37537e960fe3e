"""The domain and agent registries describe the envs and agents they name."""

from __future__ import annotations

import numpy as np
import pytest

from serlfd_cli.agents import AGENTS
from serlfd_cli.envs import DOMAINS, make_env, split_observation


def test_the_paper_s_domains_and_agents_in_the_paper_s_order():
    assert list(DOMAINS) == ["robot-push-simple", "robot-push", "robot-remove-and-push", "pacman"]
    assert list(AGENTS) == ["td3", "sac", "sql"]
    assert [(a, AGENTS[a].fits(DOMAINS["pacman"])) for a in AGENTS] == [
        ("td3", False),
        ("sac", False),
        ("sql", True),
    ]


@pytest.mark.parametrize("name", list(DOMAINS))
def test_a_domain_spec_matches_its_env(name):
    spec = DOMAINS[name]
    env = make_env(name)
    try:
        obs, _ = env.reset(seed=0)
        x, p = split_observation(obs, len(spec.predicate_names))
        assert env.spec.id == spec.env_id
        assert tuple(env.unwrapped.predicate_names) == spec.predicate_names
        assert env.action_space == spec.action_space
        assert env.unwrapped.max_episode_steps == spec.max_episode_steps
        assert x.dtype == np.dtype(spec.state_dtype)
        assert spec.state_shape is None or x.shape == spec.state_shape
        assert spec.state_shape is not None or x.ndim == 1
        keymap = spec.load("keymap")
        assert all(
            env.action_space.contains(np.asarray(a).astype(env.action_space.dtype))
            for a in keymap.values()
        )
        assert spec.load("expert")(env) in keymap
        names = set(spec.predicate_names)
        for true, distractors in spec.explanation_keys or ():
            assert true in names and set(distractors) <= names and true not in distractors
        for layout in spec.colour_layouts:
            env.reset(seed=0, options={"colour_layout": layout})
            assert env.unwrapped.colour_layout == layout
    finally:
        env.close()


def test_the_agent_registry_is_light_and_writes_the_cli_s_agent_lists():
    """``--agent``'s help and completion come from the registry, which imports no torch."""
    import subprocess
    import sys

    code = (
        "import sys; import serlfd_cli.cli, serlfd_cli.completion; "
        "from serlfd_cli.agents import AGENTS; "
        "assert 'torch' not in sys.modules, 'torch imported'; print(list(AGENTS))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["['td3',", "'sac',", "'sql']"]

    from serlfd_cli.agents import AgentSpec, agent_help, register_agent
    from serlfd_cli.completion import complete_agent

    assert agent_help() == "td3 (TD3fD), sac (SACfD) or sql (SQLfD)"
    register_agent(
        AgentSpec("toy", "ToyfD", "Toy", "x:Config", "x:Toy", type(DOMAINS["pacman"].action_space))
    )
    try:
        assert agent_help().endswith(", sql (SQLfD) or toy (ToyfD)")
        assert complete_agent("to") == [("toy", "ToyfD (pacman)")]
    finally:
        AGENTS.pop("toy")
