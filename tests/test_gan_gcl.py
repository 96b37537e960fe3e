"""SA-GAN-GCL as the paper's Eq. 2 (``explain/airl.py``): its q, its absorbing state, its seed."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from scipy.stats import norm

from serlfd_cli.agents.td3 import TD3Config, TD3fD
from serlfd_cli.algorithm import Trainer
from serlfd_cli.algorithm.replay import OutcomeBuffer
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.variants import get_variant

SMOKE = ["tracking.rerun_every=0", "train.episodes=3"]


def _trainer(tmp_path, seed=5, name="run"):
    recipe = load_recipe(recipe_path("robot-push-simple", "td3"), profile="smoke", overrides=SMOKE)
    return Trainer(recipe, get_variant("gan-gcl"), seed)


def test_td3_q_is_the_density_of_its_clipped_exploration_noise():
    space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    agent = TD3fD(TD3Config(), (3,), 1, space, "cpu", torch.Generator().manual_seed(0))
    x, z = torch.zeros(3, 3), torch.zeros(3, 1)
    with torch.no_grad():
        mean = agent._policy(agent.actor, x, z)
    agent.act(np.zeros(3), np.zeros(1), explore=True)  # the first call's std: expl_noise
    sigma = agent.config.expl_noise
    inside = mean + torch.tensor([0.05, -0.03])
    a = torch.stack([inside[0], torch.tensor([1.0, -1.0]), torch.tensor([1.0, inside[2, 1]])])
    got = agent.behaviour_log_density(x, z, a)
    m = mean.double().numpy()
    want = torch.tensor(
        [
            norm.logpdf(a[0].numpy(), m[0], sigma).sum(),
            norm.logsf(1.0, m[1, 0], sigma) + norm.logcdf(-1.0, m[1, 1], sigma),
            norm.logsf(1.0, m[2, 0], sigma) + norm.logpdf(float(a[2, 1]), m[2, 1], sigma),
        ],
        dtype=torch.float32,
    )
    assert torch.allclose(got, want, rtol=1e-4, atol=1e-3)
    # the noise decays, the density of the same action sharpens: q follows the policy that samples
    agent.n_explore = agent.config.expl_noise_decay_steps
    agent.act(np.zeros(3), np.zeros(1), explore=True)
    assert agent.behaviour_log_density(x[:1], z[:1], mean[:1])[0] > got[0] + 2 * math.log(10)


def test_outcome_buffer_takes_exactly_its_extra_fields():
    rng = np.random.default_rng(0)
    buf = OutcomeBuffer(8, (3,), np.float32, 2, (2,), np.float32, rng, extra=("terminated",))
    step = dict(
        x=np.zeros((2, 3)), p=np.zeros((2, 2)), a=np.zeros((2, 2)), r=np.zeros(2),
        x2=np.zeros((2, 3)), p2=np.zeros((2, 2)),
    )  # fmt: skip
    with pytest.raises(ValueError, match="extra fields"):
        buf.add_episode(**step)
    buf.add_episode(**step, terminated=np.array([False, True]))
    assert buf.sample(4).terminated.dtype == bool and buf.sample(4).log_q is None


def test_a_constant_added_to_the_learned_reward_is_worth_the_same_ended_or_not(tmp_path):
    """The survival bias cannot arise: shifting r^_theta by c raises every TD target by c / (1 -
    gamma), whether the step ended the episode (absorbing state) or the next state bootstraps
    (whose value the same shift raises by c / (1 - gamma) at the fixed point)."""
    trainer = _trainer(tmp_path)
    trainer.setup()
    trainer.train_episode()
    gamma, c = trainer.recipe.replay.gamma, 3.0
    batches = []
    for shift in (0.0, c):
        bias = trainer.discriminator.net.head[-1].bias
        with torch.no_grad():
            bias += shift
        state = trainer.rng.np.bit_generator.state
        batches.append(trainer.agent_batch(512)[0])
        trainer.rng.np.bit_generator.state = state  # the same rows both times
    before, after = batches
    assert torch.equal(before.done1, after.done1) and bool(before.donen.any())
    value = c / (1 - gamma)
    one = (after.r1 - before.r1) + gamma * (1 - after.done1) * value
    n = (after.rn - before.rn) + after.gamma_n * (1 - after.donen) * value
    assert torch.allclose(one, torch.full_like(one, value), rtol=1e-4)
    assert torch.allclose(n, torch.full_like(n, value), rtol=1e-4)


def test_same_seed_same_numbers_and_a_restored_run_goes_on_as_one(tmp_path):
    histories = []
    for name in ("a", "b"):
        trainer = _trainer(tmp_path, name=name)
        trainer.setup()
        rows = [trainer.train_episode()[0] for _ in range(2)]
        histories.append([{k: v for k, v in r.items() if k != "steps_per_second"} for r in rows])
    assert histories[0] == histories[1]
    assert histories[0][-1]["se_loss"] > 0 and "gan_rhat_absorbing" in histories[0][-1]

    whole = _trainer(tmp_path, name="whole")
    whole.setup()
    whole.train_episode()
    saved = io.BytesIO()
    torch.save(whole.state_dict(), saved)
    saved.seek(0)
    restored = _trainer(tmp_path, name="restored")
    restored.load_state_dict(torch.load(saved, weights_only=False))
    went_on = {k: v for k, v in whole.train_episode()[0].items() if k != "steps_per_second"}
    resumed = {k: v for k, v in restored.train_episode()[0].items() if k != "steps_per_second"}
    assert went_on == resumed
