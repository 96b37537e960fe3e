"""Claim 1's machinery: the SE-Net's diagnostics, the recipe field of each suspect, labels."""

import math

import numpy as np
import pytest
import torch

from serlfd_cli.algorithm import Trainer
from serlfd_cli.algorithm.replay import OutcomeBuffer
from serlfd_cli.envs import DOMAINS
from serlfd_cli.errors import SerlfdError
from serlfd_cli.explain.discriminator import SelfExplainer, auc, reward_estimate
from serlfd_cli.explain.senet import SENetConfig
from serlfd_cli.explain.shaping import active_utilities, encode, n_utilities, per_predicate
from serlfd_cli.grid.train import train
from serlfd_cli.variants import get_variant

# --- the formulas ----------------------------------------------------------------------------


def test_onehot_encoding_and_its_per_predicate_views():
    p = torch.tensor([[1.0, -1.0, 1.0]])
    enc = encode(p, "onehot")
    assert enc.tolist() == [[0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0]]  # [false x3, true x3, bias]
    assert n_utilities(3, "onehot") == 7 and n_utilities(3, "signed") == 3
    u = torch.tensor([[1.0, 2.0, 3.0, 10.0, 20.0, 30.0, 5.0]])
    assert per_predicate(u, 3, "onehot").tolist() == [[9.0, 18.0, 27.0]]
    assert active_utilities(u, p, "onehot").tolist() == [[10.0, 2.0, 30.0]]
    assert torch.equal(encode(p, "signed"), p)


def test_reward_weight_and_clamp_inside_the_logit():
    h_s, h_s2, r = torch.tensor([1.0, 0.0]), torch.tensor([3.0, 0.0]), torch.tensor([10.0, 100.0])
    assert reward_estimate(h_s, h_s2, r).tolist() == [12.0, 100.0]
    assert reward_estimate(h_s, h_s2, r, reward_weight=0.0).tolist() == [2.0, 0.0]
    assert reward_estimate(h_s, h_s2, r, clamp=50.0).tolist() == [12.0, 50.0]


def test_auc_is_the_mann_whitney_statistic():
    assert auc(torch.tensor([3.0, 4.0]), torch.tensor([1.0, 2.0])) == 1.0
    assert auc(torch.tensor([1.0]), torch.tensor([2.0])) == 0.0
    assert auc(torch.tensor([1.0, 1.0]), torch.tensor([1.0])) == 0.5
    assert auc(torch.tensor([1.0, 3.0]), torch.tensor([2.0])) == 0.5


def _explainer(n_pred=6, **config):
    return SelfExplainer(
        (4,), n_pred, SENetConfig(hidden=(8,), **config), torch.Generator().manual_seed(0)
    )


def test_explanation_accuracy_ranks_true_above_distractors():
    ex = _explainer(n_pred=3)
    last = ex.net._linears[-1]
    with torch.no_grad():  # u = (bias) = [2, -1, 0.5] whatever the state
        last.weight.zero_()
        last.bias.copy_(torch.tensor([2.0, -1.0, 0.5]))
    x = torch.randn(5, 4)
    signed, by_abs = ex.explanation_accuracy(x, [(0, 1), (2, 1)])
    assert signed == 1.0  # 2 > -1 and 0.5 > -1
    assert by_abs == 0.5  # |2| > |-1| but |0.5| < |-1|
    with torch.no_grad():
        last.bias.zero_()
    assert ex.explanation_accuracy(x, [(0, 1)]) == (0.5, 0.5)  # ties: cannot tell them apart


def test_explanation_keys_name_real_predicates():
    for spec in DOMAINS.values():
        names = set(spec.predicate_names)
        for true, distractors in spec.explanation_keys or ():
            assert true in names and set(distractors) <= names and true not in distractors


def test_state_utilities_clip_and_normalise():
    u, p = torch.tensor([[300.0, -4.0]]), torch.tensor([[1.0, -1.0]])
    assert _explainer(2, u_in_state="clip").state_utilities(u, p).tolist() == [[100.0, -4.0]]
    v = _explainer(2, u_in_state="normalise").state_utilities(u, p)
    assert math.isclose(float(v.norm()), math.sqrt(2), rel_tol=1e-5)
    assert torch.equal(_explainer(2).state_utilities(u, p), u)


def test_evaluate_reports_heldout_numbers_and_changes_nothing():
    ex = _explainer(n_pred=2)
    before = [t.clone() for t in ex.net.parameters()]
    g = torch.Generator().manual_seed(1)

    def batch(n, r):
        return {
            "x": torch.randn(n, 4, generator=g),
            "p": torch.ones(n, 2),
            "a": torch.zeros(n, 4),
            "r": torch.full((n,), r),
            "x2": torch.randn(n, 4, generator=g),
            "p2": torch.ones(n, 2),
        }

    out = ex.evaluate(batch(8, 50.0), batch(8, -50.0), lambda x, z, a: math.log(0.1))
    assert out["se_heldout_auc"] == 1.0  # r alone separates them
    assert out["se_logit_r_success"] == 50.0 and out["se_logit_r_failure"] == -50.0
    assert out["se_log_q_success"] == pytest.approx(math.log(0.1))
    assert all(torch.equal(a, b) for a, b in zip(before, ex.net.parameters(), strict=True))


def test_outcome_buffer_newest_wraps_and_draws_nothing():
    rng = np.random.default_rng(0)
    buf = OutcomeBuffer(5, (1,), np.float32, 1, (1,), np.float32, rng=rng)
    state = rng.bit_generator.state
    for i in range(7):
        buf.add([i], [1.0], [0.0], 0.0, [i], [1.0])
    assert buf.newest(3).x[:, 0].tolist() == [4.0, 5.0, 6.0]
    assert buf.newest(10).x[:, 0].tolist() == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert rng.bit_generator.state == state


# --- the agent's side ------------------------------------------------------------------------


def test_td3_gaussian_log_q_is_the_exploration_density(smoke_recipe):
    recipe = smoke_recipe("robot-push-simple", "td3", "td3.log_q=gaussian")
    trainer = Trainer(recipe, get_variant("se"), 0)
    agent = trainer.agent
    x = torch.randn(3, *trainer.x_shape)
    z = torch.randn(3, agent.z_dim)
    a = torch.rand(3, 4) * 2 - 1
    mean = agent._policy(agent.actor, x, z)
    sigma = agent.exploration_sigma * agent.scale
    want = torch.distributions.Normal(mean, sigma).log_prob(a).sum(-1)
    assert torch.allclose(agent.log_q(x, z, a), want, atol=1e-4)


def test_target_noise_follows_the_exploration_schedule_when_asked(smoke_recipe):
    recipe = smoke_recipe("robot-push-simple", "td3", "td3.target_noise_schedule=exploration")
    agent = Trainer(recipe, get_variant("rlfd"), 0).agent
    assert agent.target_sigma == agent.exploration_sigma == recipe.td3.expl_noise
    agent.n_explore = recipe.td3.expl_noise_decay_steps
    assert agent.target_sigma == pytest.approx(recipe.td3.expl_noise_final)
    assert Trainer(smoke_recipe(), get_variant("rlfd"), 0).agent.target_sigma == 0.2


def test_step_cost_reaches_the_agent_reward_not_the_score(tmp_path, smoke_recipe):
    trainer = Trainer(
        smoke_recipe("robot-push-simple", "td3", "train.step_cost=-0.5"),
        get_variant("rlfd"),
        5,
    )
    trainer.setup()
    state = trainer.rng.state()
    with_cost, _ = trainer.agent_batch(8)
    trainer.rng.load_state(state)  # the same draw again, without the cost
    trainer.recipe.train.step_cost = 0.0
    without, _ = trainer.agent_batch(8)
    assert torch.allclose(with_cost.r1, without.r1 - 0.5)
    assert not torch.allclose(with_cost.rn, without.rn)
    trainer.recipe.train.step_cost = -0.5
    ep, _ = trainer.rollout("random")
    assert ep.score == pytest.approx(float(np.sum(ep.r)))


def test_bad_suspect_fields_name_the_field(smoke_recipe):
    with pytest.raises(SerlfdError, match="senet.encoding"):
        smoke_recipe("robot-push-simple", "td3", "senet.encoding=binary")
    with pytest.raises(SerlfdError, match="td3.log_q"):
        smoke_recipe("robot-push-simple", "td3", "td3.log_q=uniform")
    with pytest.raises(SerlfdError, match="senet.u_in_state"):
        smoke_recipe("robot-push-simple", "td3", "senet.u_in_state=tanh")


# --- the trainer: held-out slice, diagnostics, frozen SE-Net, the swapped episode -----------


def test_holdout_slice_takes_every_kth_episode_of_each_class(tmp_path, smoke_recipe):
    trainer = Trainer(
        smoke_recipe("robot-push-simple", "td3", "senet.holdout_every=2"),
        get_variant("se"),
        1,
    )
    trainer.setup()  # the 8 demos are successes: 4 held out, 4 trained on
    n_demo = sum(len(d.r) for d in trainer.demos)
    assert len(trainer.buffers.heldout["success"]) + len(trainer.buffers.success) == n_demo
    assert trainer.buffers.filed["success"] == len(trainer.demos)
    held = sum(len(d.r) for i, d in enumerate(trainer.demos) if i % 2 == 1)
    assert len(trainer.buffers.heldout["success"]) == held
    off = Trainer(
        smoke_recipe("robot-push-simple", "td3", "senet.holdout_every=0"),
        get_variant("se"),
        1,
    )
    off.setup()
    assert len(off.buffers.success) == n_demo and off.buffers.heldout["success"] is None


@pytest.mark.parametrize("encoding", ["signed", "onehot"])
def test_diagnostics_every_episode(tmp_path, encoding, smoke_recipe):
    recipe = smoke_recipe(
        "robot-push-simple",
        "td3",
        f"senet.encoding={encoding}",
        "senet.holdout_every=2",
        "train.episodes=3",
    )
    rows = []
    train(recipe, get_variant("se"), 2, tmp_path, progress=lambda ep, m: rows.append(m))
    for m in rows:
        for key in (
            "se_heldout_auc",
            "se_heldout_loss",
            "se_delta_h_success",
            "se_logit_r_failure",
            "shaping_success",
            "shaping_batch",
            "se_u_abs_max",
            "se_explanation_accuracy",
            "se_explanation_accuracy_abs",
            "one_object_rate_100",
        ):
            assert key in m and np.isfinite(m[key]), key
        assert 0.0 <= m["se_explanation_accuracy"] <= 1.0
    baseline = []
    train(recipe, get_variant("rlfd"), 2, tmp_path / "b", progress=lambda ep, m: baseline.append(m))
    assert "one_object_rate_100" in baseline[-1] and "se_heldout_auc" not in baseline[-1]


def test_frozen_senet_keeps_its_initial_weights(tmp_path, smoke_recipe):
    recipe = smoke_recipe(
        "robot-push-simple", "td3", "senet.updates_per_episode=0", "train.episodes=2"
    )
    trainer = Trainer(recipe, get_variant("se"), 4)
    before = [t.clone() for t in trainer.explainer.net.parameters()]
    trainer.setup()
    for _ in range(2):
        trainer.train_episode()
    assert all(
        torch.equal(a, b) for a, b in zip(before, trainer.explainer.net.parameters(), strict=True)
    )


def test_swapped_layout_episode_is_greedy_and_in_the_other_layout(tmp_path, smoke_recipe):
    trainer = Trainer(
        smoke_recipe("robot-push-simple", "td3", "tracking.rerun_every=2"),
        get_variant("se"),
        6,
    )
    trainer.setup()
    sigma_calls = trainer.agent.n_explore
    ep = trainer.swapped_layout_episode()
    assert trainer.env.unwrapped.colour_layout == "yellow_on_L1"
    assert trainer.agent.n_explore == sigma_calls  # no exploration noise drawn
    assert len(ep.frames) == len(ep.r) + 1 and len(ep.utilities) == len(ep.frames)
    assert Trainer(smoke_recipe(), get_variant("se"), 6).swapped_layout_episode() is None
    assert Trainer(smoke_recipe(), get_variant("rlfd"), 6).swapped_layout_episode() is None


def test_explosion_watch_warns_once_after_patience():
    from serlfd_cli.explain.discriminator import CHANCE_LOSS, ExplosionWatch

    watch = ExplosionWatch(factor=10.0, patience=3)
    big = {"se_heldout_loss": 11 * CHANCE_LOSS, "se_logit_success": 1760.0, "se_log_q_min": -16.8}
    assert watch.check(1, big) is None and watch.check(2, {"se_heldout_loss": 1.0}) is None
    lines = [watch.check(e, big) for e in range(3, 9)]
    assert lines[:2] == [None, None] and "blown up at episode 5" in lines[2]
    assert "1760.0" in lines[2] and "-16.8" in lines[2] and lines[3:] == [None] * 3


def test_discriminator_guards_are_logged():
    ex = _explainer(n_pred=2)
    g = torch.Generator().manual_seed(2)
    b = {
        "x": torch.randn(4, 4, generator=g),
        "p": torch.ones(4, 2),
        "a": torch.zeros(4, 4),
        "r": torch.tensor([0.0, 0.0, 100.0, 0.0]),
        "x2": torch.randn(4, 4, generator=g),
        "p2": torch.ones(4, 2),
    }
    m = ex.update(b, b, lambda x, z, a: torch.tensor([-1.0, -2.0, -3.0, -30.0]))
    assert m["se_log_q_min"] == -30.0 and m["se_log_q_max"] == -1.0
    assert m["se_logit_large_share"] == pytest.approx(0.5)  # r = 100 and -log q = 30, twice each


def test_results_folder_probe_is_safe_from_concurrent_grids(tmp_path):
    """Two grids started at once (a study runs two) each probe the folder."""
    from concurrent.futures import ThreadPoolExecutor

    from serlfd_cli.grid.checkpoints import check_writable

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(lambda _: check_writable(tmp_path), range(200)))
    assert list(tmp_path.iterdir()) == []
