"""An agent the package has never heard of, defined entirely here: register it, write its recipe,
and train it through the CLI with the SE-Net, without touching ``serlfd_cli/``.

LinDPG: a deterministic policy-gradient agent (Silver et al. 2014) with a tanh-linear actor and
one MLP critic, trained on the batch's 1-step and n-step targets. Its config adds two fields to
the ones every agent has (``AgentConfig``); the discount reaches it in the batch.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from gymnasium.spaces import Box
from pydantic import Field
from torch import nn

from serlfd_cli.agents import AGENTS, AgentSpec, register_agent
from serlfd_cli.agents.base import AgentBase, AgentBatch, AgentConfig, make_adam, polyak_update
from serlfd_cli.agents.networks import init_from_generator
from serlfd_cli.agents.registry import unregister_agent

DEMOS = Path(__file__).resolve().parents[1] / "demos" / "robot-push-simple"


class LinDPGConfig(AgentConfig):
    """LinDPG's own fields; tau, weight_decay, lambda_nstep and grad_clip come from the base."""

    default_overrides = {"tau": 0.05}

    lr: float = Field(1e-3, gt=0, description="Adam learning rate of the actor and the critic.")
    noise: float = Field(0.2, gt=0, description="Std of the Gaussian exploration noise.")


class LinDPG(AgentBase):
    """mu(s) = tanh(W [x, z] + b); Q(s, a) an MLP of [x, z, a]."""

    _counters = ("n_updates",)

    def __init__(self, config, x_shape, z_dim, action_space, device, generator):
        self.config, self.n_updates = config, 0
        self._setup_rng(device, generator)
        d, k = int(np.prod(x_shape)) + z_dim, action_space.shape[0]
        self.actor = init_from_generator(nn.Linear(d, k), generator).to(self.device)
        critic = nn.Sequential(nn.Linear(d + k, 32), nn.ReLU(), nn.Linear(32, 1))
        self.critic = init_from_generator(critic, generator).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self._nets = {"actor": self.actor, "critic": self.critic, "target": self.critic_target}
        wd = config.weight_decay
        self._optims = {
            "actor": make_adam(self.actor.parameters(), config.lr, wd),
            "critic": make_adam(self.critic.parameters(), config.lr, wd),
        }

    def _mu(self, x, z):
        return torch.tanh(self.actor(torch.cat([x.flatten(1).float(), z.float()], 1)))

    def _q(self, net, x, z, a):
        return net(torch.cat([x.flatten(1).float(), z.float(), a.float()], 1)).squeeze(1)

    @torch.no_grad()
    def act(self, x, z, explore):
        a = self._mu(self._tensor(x), self._tensor(z))[0]
        if explore:
            a = a + self.config.noise * torch.randn(a.shape, generator=self.gen, device=a.device)
        return a.clamp(-1.0, 1.0).cpu().numpy()

    @torch.no_grad()
    def log_q(self, x, z, a):
        mean, s = self._mu(x, z), self.config.noise
        g = -0.5 * ((a.reshape(mean.shape) - mean) / s) ** 2 - math.log(s * math.sqrt(2 * math.pi))
        return g.sum(-1)

    def update(self, b: AgentBatch):
        c = self.config
        with torch.no_grad():
            x2, z2 = torch.cat([b.x1, b.xn]), torch.cat([b.z1, b.zn])
            v = self._q(self.critic_target, x2, z2, self._mu(x2, z2))
            y = (
                torch.cat([b.r1, b.rn])
                + torch.cat([b.gamma_1, b.gamma_n]) * (1 - torch.cat([b.done1, b.donen])) * v
            )
            y1, yn = y.chunk(2)
        q = self._q(self.critic, b.x, b.z, b.a)
        td = (q - y1) ** 2 + c.lambda_nstep * (q - yn) ** 2
        critic_loss = (b.weights * td).mean()
        self._optims["critic"].zero_grad()
        critic_loss.backward()
        self._optims["critic"].step()
        actor_loss = -self._q(self.critic, b.x, b.z, self._mu(b.x, b.z)).mean()
        self._optims["actor"].zero_grad()
        actor_loss.backward()
        self._optims["actor"].step()
        polyak_update(self.critic_target, self.critic, c.tau)
        self.n_updates += 1
        return self._finish({"critic_loss": critic_loss, "actor_loss": actor_loss}, td.detach())

    def to(self, device):
        for net in self._nets.values():
            net.to(device)
        self.device = torch.device(device)
        self._move_optim_state(self.device)
        return self


RECIPE = {
    "domain": "robot-push-simple",
    "agent": "lindpg",
    "senet": {"hidden": [16]},
    "shaping": {"scale": 0.05, "clip": 10.0, "nonpositive": True},
    "profiles": {
        "smoke": {
            "tracking.rerun_every": 0,
            "tracking.checkpoint_every": 1,
            "train.episodes": 2,
            "train.batch_size": 8,
            "train.updates_per_step": 1,
            "train.pretrain_steps": 4,
            "train.initial_random_steps": 20,
            "train.max_episode_steps": 10,
            "replay.capacity": 1000,
            "senet.success_capacity": 1000,
            "senet.failure_capacity": 1000,
            "senet.batch_size": 8,
        }
    },
}


@pytest.fixture
def lindpg(tmp_path):
    spec = register_agent(AgentSpec("lindpg", "LinDPGfD", "LinDPG", LinDPGConfig, LinDPG, Box))
    recipe = tmp_path / "robot-push-simple_lindpg.yaml"
    recipe.write_text(yaml.safe_dump(RECIPE))
    yield spec, recipe
    unregister_agent("lindpg")


def test_its_recipe_takes_the_base_fields_and_its_own_defaults(lindpg):
    from serlfd_cli.recipes import load_recipe

    _, path = lindpg
    recipe = load_recipe(path, "smoke")
    assert isinstance(recipe.agent_config, LinDPGConfig)
    assert recipe.lindpg.tau == 0.05 and recipe.lindpg.lambda_nstep == 1.0
    assert "lindpg.noise" in recipe.flat_params() and "td3.tau" not in recipe.flat_params()
    assert recipe.digest() != load_recipe(path, "smoke", ["lindpg.noise=0.3"]).digest()


def test_a_bad_field_of_its_section_is_named_where_it_was_written(lindpg, tmp_path):
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.recipes import load_recipe

    _, path = lindpg
    with pytest.raises(SerlfdError, match=r"--set.*lindpg.noise=-1"):
        load_recipe(path, "smoke", ["lindpg.noise=-1"])
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**RECIPE, "lindpg": {"noise": 0.1, "gamma": 0.9}}))
    with pytest.raises(SerlfdError, match=r"lindpg.gamma.*replay.gamma"):
        load_recipe(bad, "smoke")


def test_it_trains_through_the_cli_with_the_se_net(lindpg, tmp_path, cli):
    """TD3fD+SE's loop with LinDPG in TD3's place: the SE-Net, <s,p,u> and the shaped reward."""
    variant = "se"
    assert "lindpg" in AGENTS
    _, recipe = lindpg
    results = tmp_path / "results"
    trained = cli(
        *("train", "--domain", "robot-push-simple", "--agent", "lindpg", "--profile", "smoke"),
        *("--variant", variant, "--recipe", recipe, "--demos", DEMOS, "--results", results),
    )
    assert trained.exit_code == 0, (trained.output, trained.exception)
    listed = cli("runs", "--results", results, "--format", "csv")
    assert listed.exit_code == 0, (listed.output, listed.exception)
    row = next(line for line in listed.output.splitlines() if "lindpg" in line)
    assert ",FINISHED," in row and f",{variant}," in row
