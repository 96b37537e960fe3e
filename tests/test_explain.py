"""The self-explanation math (Eqs. 3-6) against hand-computed numbers, the authors' bugs kept out,
the variants table, and the SE-Net doing its job on a synthetic ambiguous problem."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from serlfd_cli.errors import SerlfdError
from serlfd_cli.explain import (
    SelfExplainer,
    SENet,
    SENetConfig,
    ShapingConfig,
    airl_reward,
    discriminator_logit,
    potential,
    reward_estimate,
    se_loss,
    shaped_reward,
    shaping_term,
)
from serlfd_cli.variants import VARIANTS, get_variant

torch.set_num_threads(1)

SMALL = SENetConfig(hidden=(16, 16))
LOG_TENTH = math.log(0.1)


def softplus(v: np.ndarray) -> np.ndarray:
    return np.log1p(np.exp(v))


def explainer(d: int = 4, n: int = 3, seed: int = 0, **kw) -> SelfExplainer:
    return SelfExplainer((d,), n, SMALL, torch.Generator().manual_seed(seed), **kw)


def random_batch(rng: np.random.Generator, n: int, d: int = 4, k: int = 3, a_dim: int = 2) -> dict:
    return {
        "x": rng.normal(size=(n, d)).astype(np.float32),
        "p": rng.choice([-1.0, 1.0], size=(n, k)).astype(np.float32),
        "a": rng.uniform(-1, 1, size=(n, a_dim)).astype(np.float32),
        "r": rng.normal(size=n).astype(np.float32),
        "x2": rng.normal(size=(n, d)).astype(np.float32),
        "p2": rng.choice([-1.0, 1.0], size=(n, k)).astype(np.float32),
    }


def u_np(ex: SelfExplainer, x: np.ndarray) -> np.ndarray:
    return ex.utilities(x).numpy().astype(np.float64)


# --- Eq. 4 and Eq. 5 -----------------------------------------------------------------------------


def test_potential_by_hand():
    u = np.array([[0.5, -2.0, 1.0], [3.0, 0.0, -1.5]])
    p = np.array([[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0]])
    # 0.5 + 2 - 1 = 1.5 ; -3 + 0 + 1.5 = -1.5
    np.testing.assert_allclose(potential(u, p), [1.5, -1.5])
    np.testing.assert_allclose(potential(torch.tensor(u), torch.tensor(p)).numpy(), [1.5, -1.5])


@pytest.mark.parametrize(
    "h_s, h_s2, cfg, term",
    [
        (0.0, 3.0, ShapingConfig(), 0.0),  # 0.05 * 3 = 0.15, then min(., 0)
        (0.0, 3.0, ShapingConfig(nonpositive=False), 0.15),
        (1.0, -3.0, ShapingConfig(), -0.2),  # 0.05 * (-4)
        (0.0, -25.0, ShapingConfig(), -0.5),  # clipped to -10 first
        (0.0, 25.0, ShapingConfig(nonpositive=False), 0.5),  # clipped to +10
        (0.0, -25.0, ShapingConfig(clip=None), -1.25),
        (2.0, -1.0, ShapingConfig(scale=0.5, clip=2.0), -1.0),  # 0.5 * clip(-3, -2, 2)
    ],
)
def test_shaping_term_and_shaped_reward_by_hand(h_s, h_s2, cfg, term):
    assert shaping_term(np.float64(h_s), np.float64(h_s2), cfg) == pytest.approx(term)
    got = shaped_reward(torch.tensor([1.0]), torch.tensor([h_s]), torch.tensor([h_s2]), cfg)
    assert got.item() == pytest.approx(1.0 + term)


def test_configs_forbid_unknown_fields_and_keep_the_recipe_defaults():
    with pytest.raises(ValidationError):
        SENetConfig(hiden=(3,))
    with pytest.raises(ValidationError):
        ShapingConfig(scael=1.0)
    c, s = SENetConfig(), ShapingConfig()
    assert (c.hidden, c.lr, c.weight_decay, c.grad_clip, c.batch_size) == (
        (400, 300),
        1e-3,
        1e-5,
        10.0,
        64,
    )
    assert (c.updates_per_episode, c.success_capacity, c.failure_capacity) == (2, 200_000, 200_000)
    assert (s.scale, s.clip, s.nonpositive) == (0.05, 10.0, True)


# --- Eq. 3 and Eq. 6 -----------------------------------------------------------------------------


def test_logit_and_loss_by_hand():
    f_s, f_f = np.array([1.0, -0.5]), np.array([0.3, -4.0, 2.0])
    lq_s, lq_f = np.array([-1.2, 0.4]), np.array([-0.1, -2.0, 0.5])
    logit_s, logit_f = f_s - lq_s, f_f - lq_f  # [2.2, -0.9], [0.4, -2.0, 1.5]
    want = np.mean(-np.log(1 / (1 + np.exp(-logit_s)))) + np.mean(
        -np.log(1 - 1 / (1 + np.exp(-logit_f)))
    )
    got_s = discriminator_logit(torch.tensor(f_s), torch.tensor(lq_s))
    got_f = discriminator_logit(torch.tensor(f_f), torch.tensor(lq_f))
    np.testing.assert_allclose(got_s.numpy(), logit_s)
    out = se_loss(got_s, got_f)
    assert out.loss.item() == pytest.approx(want)
    assert (out.acc_success, out.acc_failure) == (0.5, pytest.approx(1 / 3))
    assert out.acc == pytest.approx(0.5 * (0.5 + 1 / 3))
    # AIRL reward: log D - log(1 - D) = the logit
    d = 1 / (1 + np.exp(-logit_s))
    np.testing.assert_allclose(
        airl_reward(torch.tensor(f_s), torch.tensor(lq_s)).numpy(), np.log(d) - np.log(1 - d)
    )


def test_loss_is_finite_for_huge_logits():
    right = se_loss(torch.tensor([1e4]), torch.tensor([-1e4]))
    wrong = se_loss(torch.tensor([-1e4]), torch.tensor([1e4]))
    assert right.loss.item() == pytest.approx(0.0, abs=1e-6)
    assert wrong.loss.item() == pytest.approx(2e4)


def _td3_log_q(x, z, a):
    return LOG_TENTH


def _sac_log_q(x, z, a):
    """A Gaussian policy's log-density of the stored action: mean 0.5 x[:, :2], std 0.3."""
    mu, std = 0.5 * x[:, :2], 0.3
    return (-0.5 * ((a - mu) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)).sum(-1)


W_SQL = np.array(
    [[1.0, -0.5, 0.2], [0.3, 0.8, -1.0], [0.0, 0.4, 0.6], [-0.7, 0.1, 0.9]], np.float32
)


def _sql_log_q(x, z, a):
    """Soft Q: log softmax(Q(s, .) / alpha)[a] with Q = x W, alpha = 0.5; a stored as an index."""
    logits = (x @ torch.from_numpy(W_SQL)) / 0.5
    return torch.log_softmax(logits, -1).gather(-1, a.long().view(-1, 1)).squeeze(-1)


def _hand_log_q(agent: str, b: dict) -> np.ndarray:
    x, a = b["x"].astype(np.float64), b["a"].astype(np.float64)
    n = len(x)
    if agent == "td3":
        return np.full(n, math.log(0.1))
    if agent == "sac":
        mu, std = 0.5 * x[:, :2], 0.3
        dens = np.exp(-0.5 * ((a - mu) / std) ** 2) / (std * math.sqrt(2 * math.pi))
        return np.log(dens).sum(-1)
    q = x @ W_SQL.astype(np.float64) / 0.5
    soft = np.exp(q - q.max(-1, keepdims=True))
    soft /= soft.sum(-1, keepdims=True)
    return np.log(soft[np.arange(n), a[:, 0].astype(int)])


@pytest.mark.parametrize(
    "agent, log_q_fn", [("td3", _td3_log_q), ("sac", _sac_log_q), ("sql", _sql_log_q)]
)
def test_explainer_loss_matches_hand_computation_for_each_agents_q(agent, log_q_fn):
    rng = np.random.default_rng(1)
    pos, neg = random_batch(rng, 5), random_batch(rng, 7)
    if agent == "sql":
        for b in (pos, neg):
            b["a"] = rng.integers(0, 3, size=(len(b["x"]), 1)).astype(np.int64)
    ex = explainer()

    def logits(b):  # Eq. 5 with lambda = 1, u from s and u' from s', minus log q (Eq. 3)
        f = b["r"] + (u_np(ex, b["x2"]) * b["p2"]).sum(-1) - (u_np(ex, b["x"]) * b["p"]).sum(-1)
        return f - _hand_log_q(agent, b)

    ls, lf = logits(pos), logits(neg)
    want = softplus(-ls).mean() + softplus(lf).mean()
    m = ex.update(pos, neg, log_q_fn)
    assert m["se_loss"] == pytest.approx(want, rel=1e-5)
    assert m["se_logit_success"] == pytest.approx(ls.mean(), rel=1e-5, abs=1e-5)
    assert m["se_acc_success"] == pytest.approx((ls > 0).mean())
    assert m["se_acc_failure"] == pytest.approx((lf < 0).mean())
    assert set(m) >= {"se_loss", "se_acc", "se_u/0", "se_u/1", "se_u/2"}


def test_log_q_fn_sees_the_stored_action_and_the_agents_z():
    rng = np.random.default_rng(2)
    pos, neg = random_batch(rng, 3), random_batch(rng, 3)
    for in_state, width in ((False, 3), (True, 6)):
        seen = []
        ex = explainer(utilities_in_state=in_state)
        u_before = u_np(ex, pos["x"])  # the update changes the net after log q is read

        def log_q(x, z, a, seen=seen):
            seen.append((x.clone(), z.clone(), a.clone()))
            return torch.zeros(len(x))

        ex.update(pos, neg, log_q)
        x, z, a = seen[0]
        np.testing.assert_array_equal(x.numpy(), pos["x"])
        np.testing.assert_array_equal(a.numpy(), pos["a"])
        assert z.shape == (3, width)
        np.testing.assert_array_equal(z[:, :3].numpy(), pos["p"])
        if in_state:  # z = [p, u(s)]
            np.testing.assert_allclose(z[:, 3:].numpy(), u_before, rtol=1e-5)


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_each_variant_state_is_one_augmentation_chosen_once(name):
    from serlfd_cli.explain.agent_state import PredicateState, UtilityState, agent_state

    variant = get_variant(name)
    aug = agent_state(variant.state, SMALL)
    assert isinstance(aug, UtilityState if variant.utilities_in_state else PredicateState)
    ex = explainer()
    p = torch.tensor([[1.0, 0.0, 1.0]])
    u = ex.utilities(torch.zeros(1, 4))
    z = aug(p, u if aug.needs_u else None)
    assert z.shape == (1, aug.z_dim(3))
    assert torch.equal(z[:, :3], p)
    if aug.needs_u:
        assert torch.equal(z[:, 3:], ex.state_utilities(u, p))


# --- the sign convention and the authors' bugs ---------------------------------------------------


def test_shaping_and_discriminator_share_the_sign_of_h():
    """Raising h(s') raises both the agent's shaped reward and the discriminator's logit
    (the authors' code used opposite signs)."""
    r, h_s = torch.tensor([0.0]), torch.tensor([0.0])
    low, high = torch.tensor([-3.0]), torch.tensor([-1.0])
    cfg = ShapingConfig()
    assert shaped_reward(r, h_s, high, cfg) > shaped_reward(r, h_s, low, cfg)
    assert discriminator_logit(reward_estimate(h_s, high, r), LOG_TENTH) > discriminator_logit(
        reward_estimate(h_s, low, r), LOG_TENTH
    )
    assert reward_estimate(h_s, high) > reward_estimate(h_s, low)  # imitation too
    # and the discriminator's f is exactly Eq. 5 unscaled and unclipped: the shaping with scale 1
    rng = np.random.default_rng(3)
    pos, neg = random_batch(rng, 6), random_batch(rng, 6)
    for b in (pos, neg):  # make h(s') - h(s) large enough that the agent's bounds would bite
        b["x2"] = b["x2"] * 100.0
    ex = explainer()
    h_s, h_s2, _, _ = ex.potentials(pos["x"], pos["p"], pos["x2"], pos["p2"])
    unbounded = ShapingConfig(scale=1.0, clip=None, nonpositive=False)
    f = shaped_reward(torch.from_numpy(pos["r"]), h_s, h_s2, unbounded)
    assert (h_s2 - h_s).abs().max() > 10.0
    m = ex.update(pos, neg, _td3_log_q)
    assert m["se_logit_success"] == pytest.approx((f - LOG_TENTH).mean().item(), rel=1e-5)


def test_next_state_utilities_come_from_the_next_state():
    """With p = p', reusing u(s) for s' gives f = r exactly; the right f differs."""
    rng = np.random.default_rng(4)
    pos, neg = random_batch(rng, 8), random_batch(rng, 8)
    for b in (pos, neg):
        b["p2"] = b["p"].copy()
    ex = explainer()
    h_s, h_s2, u, u2 = ex.potentials(pos["x"], pos["p"], pos["x2"], pos["p2"])
    np.testing.assert_allclose(u2.numpy(), u_np(ex, pos["x2"]), rtol=1e-6)
    assert not torch.allclose(h_s, h_s2)
    right = (pos["r"] + (h_s2 - h_s).numpy() - LOG_TENTH).mean()
    reused = (pos["r"] - LOG_TENTH).mean()
    assert abs(right - reused) > 1e-2
    m = ex.update(pos, neg, _td3_log_q)
    assert m["se_logit_success"] == pytest.approx(right, rel=1e-5)


@pytest.mark.parametrize("which", ["failure-empty", "failure-none", "success-empty", "both-none"])
def test_empty_buffer_skips_the_update(which):
    rng = np.random.default_rng(5)
    full = random_batch(rng, 4)
    empty = {k: v[:0] for k, v in full.items()}
    pos, neg = {
        "failure-empty": (full, empty),
        "failure-none": (full, None),
        "success-empty": (empty, full),
        "both-none": (None, None),
    }[which]
    ex = explainer()
    before = [t.clone() for t in ex.net.parameters()]
    m = ex.update(pos, neg, _td3_log_q)
    assert m == {"se_skipped": 1.0}
    assert all(torch.equal(a, b) for a, b in zip(before, ex.net.parameters(), strict=True))
    assert all(torch.isfinite(t).all() for t in ex.net.parameters())


# --- SE-Net, imitation mode, checkpoints ---------------------------------------------------------


def test_senet_shapes_and_seeded_init():
    before = torch.random.get_rng_state()
    a = SENet((5,), 3, SMALL, torch.Generator().manual_seed(7))
    b = SENet((5,), 3, SMALL, torch.Generator().manual_seed(7))
    c = SENet((5,), 3, SMALL, torch.Generator().manual_seed(8))
    assert torch.equal(torch.random.get_rng_state(), before)  # the global stream is untouched
    x = torch.randn(4, 5, generator=torch.Generator().manual_seed(0))
    assert a(x).shape == (4, 3)
    assert torch.equal(a(x), b(x)) and not torch.equal(a(x), c(x))
    frames = SENet((9, 36, 100), 2, SENetConfig(hidden=(32,)), torch.Generator().manual_seed(0))
    img = torch.randint(
        0, 256, (2, 9, 36, 100), dtype=torch.uint8, generator=torch.Generator().manual_seed(0)
    )
    out = frames(img)
    assert out.shape == (2, 2) and torch.isfinite(out).all()
    assert torch.allclose(out, frames.head(frames.encoder(img.float() / 255.0)))
    ex = SelfExplainer((9, 36, 100), 2, SENetConfig(hidden=(32,)), torch.Generator().manual_seed(0))
    assert ex.utilities(img[0].numpy()).shape == (2,)  # one unbatched frame stack


def test_imitation_mode_ignores_env_reward_and_rewards_with_airl():
    rng = np.random.default_rng(6)
    demo, agent = random_batch(rng, 5), random_batch(rng, 5)
    ex = explainer(mode="imitation")
    h_s, h_s2, _, _ = ex.potentials(demo["x"], demo["p"], demo["x2"], demo["p2"])
    want = (h_s2 - h_s - LOG_TENTH).numpy()
    np.testing.assert_allclose(ex.imitation_reward(demo, _td3_log_q).numpy(), want, rtol=1e-5)
    no_r = {k: v for k, v in demo.items() if k != "r"}
    m = explainer(mode="imitation").update(
        no_r, {k: v for k, v in agent.items() if k != "r"}, _td3_log_q
    )
    m_r = explainer(mode="imitation").update({**demo, "r": demo["r"] + 100.0}, agent, _td3_log_q)
    assert m["se_logit_success"] == pytest.approx(want.mean(), rel=1e-5)
    assert m_r["se_loss"] == pytest.approx(m["se_loss"])
    with pytest.raises(ValueError):
        explainer(mode="gail")


def test_state_dict_round_trip_includes_the_optimizer():
    rng = np.random.default_rng(7)
    batches = [(random_batch(rng, 8), random_batch(rng, 8)) for _ in range(3)]
    a = explainer(seed=0)
    a.update(*batches[0], _td3_log_q)
    b = explainer(seed=99)
    b.load_state_dict(a.state_dict())
    x = batches[1][0]["x"]
    assert torch.equal(a.utilities(x), b.utilities(x))
    for pos, neg in batches[1:]:  # Adam's moments came along: the next steps agree exactly
        assert a.update(pos, neg, _td3_log_q) == b.update(pos, neg, _td3_log_q)
    with pytest.raises(ValueError):
        explainer(mode="imitation").load_state_dict(a.state_dict())


# --- variants ------------------------------------------------------------------------------------


def test_variants_table():
    rows = {
        n: (v.state, v.reward, v.uses_se, v.se_mode, v.label_for("td3"), v.colour)
        for n, v in VARIANTS.items()
    }
    assert rows == {
        "rlfd": ("<s,p>", "env", False, None, "TD3fD", "#5488DD"),
        "se": ("<s,p,u>", "shaped", True, "outcome", "TD3fD+SE (paper logit)", "#DA4D4D"),
        "se-nu": ("<s,p>", "shaped", True, "outcome", "TD3fD+SE+nu (paper logit)", "#C566C7"),
        "se-nrs": ("<s,p,u>", "env", True, "outcome", "TD3fD+SE+nrs (paper logit)", "#88CEBF"),
        "gan-gcl": ("<s,p>", "airl", False, None, "SA-GAN-GCL+TD3", "#EDB732"),
        "gan-gcl-potential": (
            "<s,p>", "discriminator", True, "imitation", "SA-GAN-GCL+TD3 (potential f)", "#A67C12"
        ),
        "se-rfree": ("<s,p,u>", "shaped", True, "outcome", "TD3fD+SE (r-free logit)", "#5C0E0E"),
        "se-nu-rfree": ("<s,p>", "shaped", True, "outcome", "TD3fD+SE+nu (r-free logit)", "#7A2A7C"),
        "se-nrs-rfree": ("<s,p,u>", "env", True, "outcome", "TD3fD+SE+nrs (r-free logit)", "#3C8C7C"),
    }  # fmt: skip
    assert {n: v.logit for n, v in VARIANTS.items()} == {
        "rlfd": None, "se": "paper", "se-nu": "paper", "se-nrs": "paper", "gan-gcl": None,
        "se-rfree": "r-free", "se-nu-rfree": "r-free", "se-nrs-rfree": "r-free",
        "gan-gcl-potential": None,
    }  # fmt: skip
    assert get_variant("se-nu").label_for("sac") == "SACfD+SE+nu (paper logit)"
    assert get_variant("se") is VARIANTS["se"]
    with pytest.raises(AttributeError):
        get_variant("se").reward = "env"  # frozen


def test_unknown_variant_names_the_valid_ones():
    with pytest.raises(SerlfdError) as err:
        get_variant("se-nx")
    assert err.value.field == "variant"
    line = err.value.line()
    assert "se-nx" in line and all(name in line for name in VARIANTS)


# --- the SE-Net's purpose ------------------------------------------------------------------------

D_SYNTH = 6


def ambiguous_batch(rng: np.random.Generator, n: int, success: bool, relevant: int) -> dict:
    """Transitions of the synthetic ambiguous task (see the test below); predicates from x."""
    coincidental = 1 - relevant
    x = rng.normal(size=(n, D_SYNTH)).astype(np.float32)
    x2 = (x + 0.1 * rng.normal(size=(n, D_SYNTH))).astype(np.float32)

    def mag():
        return rng.uniform(0.2, 1.0, size=n).astype(np.float32)

    x[:, relevant] = -mag()  # A false at s ...
    x2[:, relevant] = mag() if success else -mag()  # ... true at s' only in successes
    b_was_false = rng.random(n) < 0.5  # B: -1 -> +1 or +1 -> +1, equally in both classes
    x[:, coincidental] = np.where(b_was_false, -mag(), mag())
    x2[:, coincidental] = mag()
    p = np.where(x[:, :2] > 0, 1.0, -1.0).astype(np.float32)
    p2 = np.where(x2[:, :2] > 0, 1.0, -1.0).astype(np.float32)
    zeros = np.zeros(n, np.float32)
    return {"x": x, "p": p, "a": np.zeros((n, 1), np.float32), "r": zeros, "x2": x2, "p2": p2}


@pytest.mark.parametrize("relevant", [0, 1])
def test_se_net_prefers_the_task_relevant_predicate_on_an_ambiguous_task(relevant):
    """Two predicates computed from a raw state x in R^6: A = x[relevant] > 0 (task-relevant) and
    B = x[1 - relevant] > 0 (coincidental); the other four coordinates are noise. Both are true at s'
    of *every* success, so the successes alone cannot tell them apart (the ambiguity).

    * success: A goes -1 -> +1; B goes -1 -> +1 or stays +1 (half each);
    * failure: A stays -1;      B goes -1 -> +1 or stays +1 (half each).

    B's transition has the same distribution in both classes, so only A separates success from
    failure; the environment reward is 0 everywhere, so only h can. Through
    f = h(s', u') - h(s, u) a success changes h by about u_A(s') + u_A(s) from A alone, so
    the discriminator (outcome mode, TD3's constant log q) can only gain by raising u_A; B's flip
    appears equally in failures, where TD3's constant -log 0.1 = +2.3 on every logit pushes failures
    towards "success" and the one lever left to push them back is a *negative* u_B. A right
    implementation therefore ends with u_A well above u_B on success states; swapping the sign of
    h in the discriminator (the authors' bug) or the labels turns this around, and the two
    parametrisations (A at index 0 or 1) rule out a preference that comes from the architecture.
    """
    rng = np.random.default_rng(11)
    ex = SelfExplainer(
        (D_SYNTH,), 2, SENetConfig(hidden=(64, 64)), torch.Generator().manual_seed(3)
    )
    for _ in range(300):
        pos = ambiguous_batch(rng, 64, True, relevant)
        neg = ambiguous_batch(rng, 64, False, relevant)
        m = ex.update(pos, neg, _td3_log_q)
    assert m["se_acc_success"] > 0.95
    test = ambiguous_batch(np.random.default_rng(12), 1000, True, relevant)
    assert (test["p2"] == 1.0).all()  # both predicates hold at every success s'
    coincidental = 1 - relevant
    for x in (test["x"], test["x2"]):
        u = ex.utilities(x).mean(0)
        assert u[relevant] - u[coincidental] > 5.0, u
        assert u[relevant] > 2.0, u
