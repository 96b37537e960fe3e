"""TD3fD, SACfD, SQLfD: hand-computed targets and log q, learning on tiny tasks, seeding, checkpoints.

Everything runs on one CPU thread with small networks; the learning tests are bounded in updates.
"""

from __future__ import annotations

import io
import math

import gymnasium
import numpy as np
import pydantic
import pytest
import torch

from serlfd_cli.agents import AgentBatch, SACConfig, SACfD, SQLConfig, SQLfD, TD3Config, TD3fD
from serlfd_cli.agents.base import Agent
from serlfd_cli.agents.networks import ImageEncoder, InputEncoder

torch.set_num_threads(1)

BOX1 = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def random_batch(
    rng: np.random.Generator, B: int, x_shape, z_dim: int, action, frames: bool = False
) -> AgentBatch:
    """action: an int (number of discrete actions) or a Box."""

    def x():
        if frames:
            return rng.integers(0, 256, (B, *x_shape), dtype=np.uint8)
        return rng.normal(size=(B, *x_shape)).astype(np.float32)

    def z():
        return rng.choice([-1.0, 1.0], size=(B, z_dim)).astype(np.float32)

    if isinstance(action, int):
        a = rng.integers(0, action, B)
    else:
        a = rng.uniform(action.low, action.high, (B, *action.shape)).astype(np.float32)
    return AgentBatch.from_numpy(
        dict(
            x=x(),
            z=z(),
            a=a,
            r1=rng.normal(size=B),
            x1=x(),
            z1=z(),
            done1=(rng.random(B) < 0.3).astype(np.float32),
            rn=rng.normal(size=B),
            xn=x(),
            zn=z(),
            donen=(rng.random(B) < 0.3).astype(np.float32),
            gamma_1=np.full(B, 0.99),
            gamma_n=0.99 ** rng.integers(1, 6, B),
            weights=rng.uniform(0.2, 1.0, B),
            is_demo=rng.random(B) < 0.5,
        )
    )


def params(agent) -> list[torch.Tensor]:
    return [p.detach().clone() for m in agent._nets.values() for p in m.parameters()]


# ---------------------------------------------------------------------------------------------
# A minimal n-step dataset over whole episodes (the real PER lives in serlfd_cli/algorithm/replay.py).


class NStepData:
    def __init__(self, episodes: list[dict], n: int, gamma: float):
        cols: dict[str, list] = {
            k: []
            for k in (
                "x",
                "z",
                "a",
                "r1",
                "x1",
                "z1",
                "done1",
                "rn",
                "xn",
                "zn",
                "donen",
                "gamma_1",
                "gamma_n",
                "is_demo",
            )
        }
        for ep in episodes:
            T = len(ep["r"])
            for t in range(T):
                last = min(t + n, T) - 1
                k = last - t + 1
                cols["x"].append(ep["x"][t])
                cols["z"].append(ep["z"][t])
                cols["a"].append(ep["a"][t])
                cols["r1"].append(ep["r"][t])
                cols["x1"].append(ep["x2"][t])
                cols["z1"].append(ep["z2"][t])
                cols["done1"].append(float(ep["term"][t]))
                cols["rn"].append(sum(gamma**i * ep["r"][t + i] for i in range(k)))
                cols["xn"].append(ep["x2"][last])
                cols["zn"].append(ep["z2"][last])
                cols["donen"].append(float(ep["term"][last]))
                cols["gamma_1"].append(gamma)
                cols["gamma_n"].append(gamma**k)
                cols["is_demo"].append(ep.get("demo", False))
        self.cols = {k: np.asarray(v) for k, v in cols.items()}
        for k in (
            "x",
            "z",
            "x1",
            "z1",
            "xn",
            "zn",
            "r1",
            "rn",
            "done1",
            "donen",
            "gamma_1",
            "gamma_n",
        ):
            self.cols[k] = self.cols[k].astype(np.float32)
        self.size = len(self.cols["r1"])

    def sample(self, rng: np.random.Generator, B: int) -> AgentBatch:
        idx = rng.integers(0, self.size, B)
        arrays = {k: v[idx] for k, v in self.cols.items()}
        arrays["weights"] = np.ones(B, np.float32)
        return AgentBatch.from_numpy(arrays)


# 1-D reaching: s in [-1, 1], a in [-1, 1], s' = clip(s + 0.25 a), r = -|s' - goal|. z = [at goal].
GOAL = 0.5


def reach_step(s: float, a: float) -> tuple[float, float]:
    s2 = float(np.clip(s + 0.25 * float(np.clip(a, -1, 1)), -1, 1))
    return s2, -abs(s2 - GOAL)


def reach_pred(s: float) -> np.ndarray:
    return np.array([1.0 if abs(s - GOAL) < 0.1 else -1.0], np.float32)


def reach_data(rng: np.random.Generator, n_episodes: int = 300, T: int = 10) -> NStepData:
    episodes = []
    for _ in range(n_episodes):
        s = float(rng.uniform(-1, 1))
        ep = {k: [] for k in ("x", "z", "a", "r", "x2", "z2", "term")}
        for _ in range(T):
            a = float(rng.uniform(-1, 1))
            s2, r = reach_step(s, a)
            for k, v in (
                ("x", [s]),
                ("z", reach_pred(s)),
                ("a", [a]),
                ("r", r),
                ("x2", [s2]),
                ("z2", reach_pred(s2)),
                ("term", False),
            ):
                ep[k].append(v)
            s = s2
        episodes.append(ep)
    return NStepData(episodes, n=3, gamma=0.9)


def reach_final_errors(agent) -> np.ndarray:
    errors = []
    for s in np.linspace(-1, 1, 9):
        for _ in range(10):
            a = agent.act(np.array([s], np.float32), reach_pred(s), explore=False)
            s, _ = reach_step(s, float(a[0]))
        errors.append(abs(s - GOAL))
    return np.asarray(errors)


# ---------------------------------------------------------------------------------------------
# networks


def test_image_encoder_flatten_size_and_input_encoder():
    enc = ImageEncoder((9, 36, 100))
    assert enc.out_dim == 64 * 1 * 9
    frames = torch.randint(0, 256, (2, 9, 36, 100), dtype=torch.uint8)
    assert enc(frames).shape == (2, 576)
    ie = InputEncoder((9, 36, 100), 4)
    assert ie.out_dim == 580
    assert ie(frames, torch.ones(2, 4)).shape == (2, 580)
    vec = InputEncoder((7,), 3)
    out = vec(torch.zeros(2, 7), torch.ones(2, 3))
    assert out.shape == (2, 10) and torch.all(out[:, 7:] == 1)


def test_agents_satisfy_protocol():
    td3 = TD3fD(TD3Config(hidden=(8,)), (3,), 2, BOX1, "cpu", gen(0))
    sac = SACfD(SACConfig(hidden=(8,)), (3,), 2, BOX1, "cpu", gen(0))
    sql = SQLfD(SQLConfig(hidden=(8,)), (3,), 2, gymnasium.spaces.Discrete(4), "cpu", gen(0))
    for agent in (td3, sac, sql):
        assert isinstance(agent, Agent)
    with pytest.raises(pydantic.ValidationError):
        TD3Config(not_a_field=1)


# ---------------------------------------------------------------------------------------------
# TD3fD


def _constant_critic(critic, c1: float, c2: float) -> None:
    """Make Q1 == c1 and Q2 == c2 everywhere: zero every parameter but the output biases."""
    with torch.no_grad():
        for p in critic.parameters():
            p.zero_()
        critic.q1.mlp.net[-1].bias.fill_(c1)
        critic.q2.mlp.net[-1].bias.fill_(c2)


def test_td3_targets_loss_and_priorities_by_hand():
    cfg = TD3Config(
        hidden=(16, 16),
        lr_critic=1e-9,
        lr_actor=1e-9,
        lambda_nstep=0.5,
        lambda_actor_prio=1.0,
    )
    agent = TD3fD(cfg, (3,), 2, BOX1, "cpu", gen(0))
    _constant_critic(agent.critic, 0.5, -0.5)
    _constant_critic(agent.critic_target, 1.0, 2.0)  # min over twin targets = 1.0
    b = random_batch(np.random.default_rng(0), 32, (3,), 2, BOX1)
    metrics, prio = agent.update(b)  # n_updates = 1: no actor step, no Polyak

    r1, d1, rn, dn, gn, w = (
        getattr(b, k).double().numpy() for k in ("r1", "done1", "rn", "donen", "gamma_n", "weights")
    )
    y1 = r1 + b.gamma_1.double().numpy() * (1 - d1) * 1.0
    yn = rn + gn * (1 - dn) * 1.0
    elem = (0.5 - y1) ** 2 + (-0.5 - y1) ** 2 + 0.5 * ((0.5 - yn) ** 2 + (-0.5 - yn) ** 2)
    assert metrics["critic_loss"] == pytest.approx(float(np.mean(w * elem)), rel=1e-5)
    # |Q1 - y1| + lambda3 * (actor loss = -Q1(s, pi(s)) = -0.5)^2
    np.testing.assert_allclose(prio, np.abs(0.5 - y1) + 0.25, rtol=1e-5, atol=1e-5)
    assert metrics["actor_loss"] == pytest.approx(float(np.mean(w * -0.5)), rel=1e-4)


def test_td3_actor_and_targets_update_every_policy_delay():
    agent = TD3fD(TD3Config(hidden=(16,), policy_delay=2), (3,), 2, BOX1, "cpu", gen(0))
    b = random_batch(np.random.default_rng(1), 16, (3,), 2, BOX1)
    actor0, target0 = params_of(agent.actor), params_of(agent.critic_target)
    agent.update(b)
    assert all(torch.equal(p, q) for p, q in zip(actor0, params_of(agent.actor), strict=True))
    assert all(
        torch.equal(p, q) for p, q in zip(target0, params_of(agent.critic_target), strict=True)
    )
    agent.update(b)
    assert not all(torch.equal(p, q) for p, q in zip(actor0, params_of(agent.actor), strict=True))
    assert not all(
        torch.equal(p, q) for p, q in zip(target0, params_of(agent.critic_target), strict=True)
    )


def params_of(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def test_td3_exploration_noise_decays_linearly_and_actions_stay_in_bounds():
    box = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
    agent = TD3fD(
        TD3Config(hidden=(8,), expl_noise=0.1, expl_noise_final=0.005, expl_noise_decay_steps=10),
        (3,),
        0,
        box,
        "cpu",
        gen(0),
    )
    x, z = np.zeros(3, np.float32), np.zeros(0, np.float32)
    assert agent.exploration_sigma == pytest.approx(0.1)
    for _ in range(5):
        a = agent.act(x, z, explore=True)
        assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    assert agent.exploration_sigma == pytest.approx(0.0525)
    for _ in range(20):
        agent.act(x, z, explore=True)
    assert agent.exploration_sigma == pytest.approx(0.005)
    greedy = [agent.act(x, z, explore=False) for _ in range(2)]
    np.testing.assert_array_equal(greedy[0], greedy[1])
    assert agent.log_q(
        torch.zeros(4, 3), torch.zeros(4, 0), torch.zeros(4, 2)
    ).tolist() == pytest.approx([math.log(0.1)] * 4)


def test_td3_learns_1d_reaching():
    rng = np.random.default_rng(0)
    data = reach_data(rng)
    cfg = TD3Config(hidden=(64, 64), lr_actor=1e-3, lr_critic=1e-3, tau=0.01, weight_decay=0.0)
    agent = TD3fD(cfg, (1,), 1, BOX1, "cpu", gen(0))
    before = reach_final_errors(agent)
    for _ in range(1500):
        agent.update(data.sample(rng, 64))
    after = reach_final_errors(agent)
    assert before.max() > 0.3 and after.max() < 0.08, (before, after)


# ---------------------------------------------------------------------------------------------
# SACfD


def test_sac_log_q_is_tanh_gaussian_density_of_the_stored_action():
    box = gymnasium.spaces.Box(-2.0, 2.0, (3,), np.float32)
    agent = SACfD(SACConfig(hidden=(16,)), (4,), 2, box, "cpu", gen(3))
    rng = np.random.default_rng(3)
    x = torch.as_tensor(rng.normal(size=(6, 4)), dtype=torch.float32)
    z = torch.as_tensor(rng.choice([-1.0, 1.0], (6, 2)), dtype=torch.float32)
    a = torch.as_tensor(rng.uniform(-1.99, 1.99, (6, 3)), dtype=torch.float32)
    got = agent.log_q(x, z, a).double().numpy()

    with torch.no_grad():
        mean, log_std = (t.double().numpy() for t in agent.actor(x, z))
    a_unit = a.double().numpy() / 2.0
    u = np.arctanh(a_unit)
    std = np.exp(log_std)
    log_normal = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    expected = (log_normal - np.log(1 - a_unit**2) - np.log(2.0)).sum(axis=1)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)
    # the stored action, not a fresh sample: repeated calls agree, different actions differ
    np.testing.assert_array_equal(got, agent.log_q(x, z, a).double().numpy())
    assert not np.allclose(got, agent.log_q(x, z, a * 0.5).double().numpy())
    # boundary actions (teleoperated +-2) stay finite
    assert torch.isfinite(agent.log_q(x, z, torch.full((6, 3), 2.0))).all()


def test_sac_update_moves_alpha_towards_target_entropy():
    agent = SACfD(
        SACConfig(hidden=(16,), policy_delay=1, lr_alpha=1e-2), (3,), 2, BOX1, "cpu", gen(0)
    )
    b = random_batch(np.random.default_rng(0), 32, (3,), 2, BOX1)
    m0, prio = agent.update(b)
    assert prio.shape == (32,) and np.all(prio >= 0)
    assert set(m0) == {"critic_loss", "q1", "actor_loss", "entropy", "alpha"}
    # entropy of a fresh wide Gaussian exceeds the target -1: alpha goes down
    for _ in range(5):
        m, _ = agent.update(b)
    assert m["alpha"] < m0["alpha"]


def test_sac_learns_1d_reaching():
    rng = np.random.default_rng(1)
    data = reach_data(rng)
    cfg = SACConfig(
        hidden=(64, 64),
        lr_actor=1e-3,
        lr_critic=1e-3,
        lr_alpha=1e-3,
        tau=0.01,
        policy_delay=1,
        weight_decay=0.0,
        init_alpha=0.1,
    )
    agent = SACfD(cfg, (1,), 1, BOX1, "cpu", gen(1))
    before = reach_final_errors(agent)
    for _ in range(1000):
        agent.update(data.sample(rng, 64))
    after = reach_final_errors(agent)
    assert before.max() > 0.3 and after.max() < 0.08, (before, after)


# ---------------------------------------------------------------------------------------------
# SQLfD

N_CELLS, RIGHT = 6, 2  # corridor cells 0..5, goal 5; actions 0 left, 1 stay, 2 right


def corridor_x(s: int) -> np.ndarray:
    return np.eye(N_CELLS, dtype=np.float32)[s]


def corridor_data(rng: np.random.Generator) -> NStepData:
    episodes = []
    for i in range(80):
        demo = i < 5
        s = 0 if demo else int(rng.integers(0, N_CELLS - 1))
        ep = {k: [] for k in ("x", "z", "a", "r", "x2", "z2", "term")}
        ep["demo"] = demo
        for _ in range(15):
            a = RIGHT if demo else int(rng.integers(0, 3))
            s2 = int(np.clip(s + a - 1, 0, N_CELLS - 1))
            term = s2 == N_CELLS - 1
            for k, v in (
                ("x", corridor_x(s)),
                ("z", np.zeros(0, np.float32)),
                ("a", a),
                ("r", float(term)),
                ("x2", corridor_x(s2)),
                ("z2", np.zeros(0, np.float32)),
                ("term", term),
            ):
                ep[k].append(v)
            s = s2
            if term:
                break
        episodes.append(ep)
    data = NStepData(episodes, n=3, gamma=0.9)
    data.cols["a"] = data.cols["a"].astype(np.int64)
    data.cols["z"] = data.cols["z"].reshape(data.size, 0)
    for k in ("z1", "zn"):
        data.cols[k] = data.cols[k].reshape(data.size, 0)
    return data


def test_sql_log_q_is_log_softmax_over_alpha():
    agent = SQLfD(
        SQLConfig(hidden=(16,), alpha=0.5), (4,), 2, gymnasium.spaces.Discrete(5), "cpu", gen(0)
    )
    rng = np.random.default_rng(0)
    x = torch.as_tensor(rng.normal(size=(7, 4)), dtype=torch.float32)
    z = torch.ones(7, 2)
    a = torch.as_tensor(rng.integers(0, 5, 7))
    with torch.no_grad():
        q = agent.q(x, z).double().numpy() / 0.5
    logp = (
        q
        - q.max(1, keepdims=True)
        - np.log(np.exp(q - q.max(1, keepdims=True)).sum(1, keepdims=True))
    )
    np.testing.assert_allclose(
        agent.log_q(x, z, a).double().numpy(), logp[np.arange(7), a.numpy()], rtol=1e-5, atol=1e-5
    )


def test_sql_soft_targets_and_margin_loss_by_hand():
    cfg = SQLConfig(hidden=(16,), alpha=0.5, margin=0.8, lambda_nstep=0.7)
    agent = SQLfD(cfg, (4,), 2, gymnasium.spaces.Discrete(3), "cpu", gen(0))
    b = random_batch(np.random.default_rng(2), 16, (4,), 2, 3)
    with torch.no_grad():
        q = agent.q(b.x, b.z).double().numpy()
        q1t = agent.q_target(b.x1, b.z1).double().numpy()
        qnt = agent.q_target(b.xn, b.zn).double().numpy()
    a = b.a.numpy()
    r1, d1, rn, dn, gn, w, demo = (
        getattr(b, k).double().numpy()
        for k in ("r1", "done1", "rn", "donen", "gamma_n", "weights", "is_demo")
    )

    def soft_v(qq):
        m = qq.max(1)
        return 0.5 * (np.log(np.exp((qq - m[:, None]) / 0.5).sum(1)) + m / 0.5)

    y1 = r1 + b.gamma_1.double().numpy() * (1 - d1) * soft_v(q1t)
    yn = rn + gn * (1 - dn) * soft_v(qnt)
    qa = q[np.arange(16), a]
    margins = np.full_like(q, 0.8)
    margins[np.arange(16), a] = 0.0
    margin_elem = (q + margins).max(1) - qa
    metrics, prio = agent.update(b)
    assert metrics["critic_loss"] == pytest.approx(
        float(np.mean(w * ((qa - y1) ** 2 + 0.7 * (qa - yn) ** 2))), rel=1e-5
    )
    assert metrics["margin_loss"] == pytest.approx(float(np.mean(demo * margin_elem)), rel=1e-5)
    np.testing.assert_allclose(prio, np.abs(qa - y1), rtol=1e-5, atol=1e-6)


def test_sql_schedules_decay_per_episode_to_their_floors():
    agent = SQLfD(SQLConfig(hidden=(8,)), (3,), 0, gymnasium.spaces.Discrete(2), "cpu", gen(0))
    agent.end_episode()
    assert agent.alpha == pytest.approx(0.1 * 0.995) and agent.margin_weight == pytest.approx(0.99)
    for _ in range(2000):
        agent.end_episode()
    assert agent.alpha == pytest.approx(0.01) and agent.margin_weight == pytest.approx(1e-4)


def test_sql_solves_corridor():
    rng = np.random.default_rng(0)
    data = corridor_data(rng)
    cfg = SQLConfig(hidden=(32, 32), lr=1e-3, alpha=0.01, tau=0.05, weight_decay=0.0)
    agent = SQLfD(cfg, (N_CELLS,), 0, gymnasium.spaces.Discrete(3), "cpu", gen(0))
    for _ in range(400):
        agent.update(data.sample(rng, 64))
    with torch.no_grad():
        q = agent.q(torch.eye(N_CELLS), torch.zeros(N_CELLS, 0))
    # the step into the goal: r = 1, terminated
    assert float(q[N_CELLS - 2, RIGHT]) == pytest.approx(1.0, abs=0.1)
    greedy = [
        agent.act(corridor_x(s), np.zeros(0, np.float32), explore=False) for s in range(N_CELLS - 1)
    ]
    assert greedy == [RIGHT] * (N_CELLS - 1)
    sampled = [agent.act(corridor_x(0), np.zeros(0, np.float32), explore=True) for _ in range(20)]
    assert all(isinstance(a, int) and 0 <= a < 3 for a in sampled)


def test_sql_cnn_path_on_pacman_frames():
    agent = SQLfD(
        SQLConfig(hidden=(32,)), (9, 36, 100), 4, gymnasium.spaces.Discrete(5), "cpu", gen(0)
    )
    b = random_batch(np.random.default_rng(0), 8, (9, 36, 100), 4, 5, frames=True)
    assert b.x.dtype == torch.uint8
    before = params(agent)
    metrics, prio = agent.update(b)
    assert all(math.isfinite(v) for v in metrics.values()) and prio.shape == (8,)
    assert not all(torch.equal(p, q) for p, q in zip(before, params(agent), strict=True))
    a = agent.act(b.x[0].numpy(), b.z[0].numpy(), explore=True)
    assert isinstance(a, int) and 0 <= a < 5
    assert agent.log_q(b.x, b.z, b.a).shape == (8,)


# ---------------------------------------------------------------------------------------------
# seeding and checkpoints

BOX2 = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
FACTORIES = {
    "td3": (lambda g: TD3fD(TD3Config(hidden=(16, 16)), (5,), 3, BOX2, "cpu", g), BOX2),
    "sac": (lambda g: SACfD(SACConfig(hidden=(16, 16)), (5,), 3, BOX2, "cpu", g), BOX2),
    "sql": (
        lambda g: SQLfD(
            SQLConfig(hidden=(16, 16)), (5,), 3, gymnasium.spaces.Discrete(4), "cpu", g
        ),
        4,
    ),
}


def _drive(agent, action, seed: int = 0) -> tuple[list, list]:
    """A few explorative acts and updates; returns the actions and the metrics."""
    rng = np.random.default_rng(seed)
    acts = [
        np.asarray(
            agent.act(rng.normal(size=5).astype(np.float32), np.ones(3, np.float32), explore=True)
        )
        for _ in range(4)
    ]
    mets = []
    for _ in range(3):
        metrics, prio = agent.update(random_batch(rng, 16, (5,), 3, action))
        mets.append((metrics, prio))
    return acts, mets


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_same_generator_state_gives_identical_agents(name):
    make, action = FACTORIES[name]
    a, b, c = make(gen(11)), make(gen(11)), make(gen(12))
    assert all(torch.equal(p, q) for p, q in zip(params(a), params(b), strict=True))
    assert not all(torch.equal(p, q) for p, q in zip(params(a), params(c), strict=True))
    acts_a, mets_a = _drive(a, action)
    acts_b, mets_b = _drive(b, action)
    for x, y in zip(acts_a, acts_b, strict=True):
        np.testing.assert_array_equal(x, y)
    for (ma, pa), (mb, pb) in zip(mets_a, mets_b, strict=True):
        assert ma == mb
        np.testing.assert_array_equal(pa, pb)
    assert all(torch.equal(p, q) for p, q in zip(params(a), params(b), strict=True))


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_state_dict_round_trip_continues_identically(name):
    make, action = FACTORIES[name]
    a = make(gen(1))
    _drive(a, action, seed=1)
    a.end_episode()
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = make(gen(2))
    b.load_state_dict(torch.load(buf, weights_only=False))
    assert all(torch.equal(p, q) for p, q in zip(params(a), params(b), strict=True))
    acts_a, mets_a = _drive(a, action, seed=5)
    acts_b, mets_b = _drive(b, action, seed=5)
    for x, y in zip(acts_a, acts_b, strict=True):
        np.testing.assert_array_equal(x, y)
    for (ma, pa), (mb, pb) in zip(mets_a, mets_b, strict=True):
        assert ma == mb
        np.testing.assert_array_equal(pa, pb)


# --- SAC's q(a|s) at the action bounds (issue 16) ---------------------------------------------


def _reference_log_prob(mean, std, a):
    """The squashed Gaussian's log-density at a (|a| < 1), in 50-digit arithmetic."""
    import mpmath

    mpmath.mp.dps = 50
    a, mean, std = mpmath.mpf(a), mpmath.mpf(mean), mpmath.mpf(std)
    u = mpmath.atanh(a)
    gauss = -(((u - mean) / std) ** 2) / 2 - mpmath.log(std) - mpmath.log(2 * mpmath.pi) / 2
    return float(gauss - mpmath.log(1 - a**2))


@pytest.mark.parametrize("action", [0.0, 0.5, -0.5, 0.999, -0.999, 1.0, -1.0])
def test_sac_log_q_is_finite_and_exact_up_to_the_bounds(action):
    import torch

    from serlfd_cli.agents.sac import squashed_gaussian_log_prob

    eps = 1e-3
    mean, log_std = (
        torch.tensor([[0.3]], dtype=torch.float64),
        torch.tensor([[-0.2]], dtype=torch.float64),
    )
    clipped = max(-1 + eps, min(1 - eps, action))
    got = squashed_gaussian_log_prob(mean, log_std, torch.tensor([[clipped]], dtype=torch.float64))
    want = _reference_log_prob(0.3, float(np.exp(-0.2)), clipped)
    assert np.isfinite(got.item())
    assert got.item() == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_sac_log_q_of_a_keyboard_action_is_moderate():
    """A +-1 demonstration action no longer scores far below an interior one (the blow-up)."""
    import torch

    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    recipe = load_recipe(recipe_path("robot-push-simple", "sac"), profile="smoke")
    agent = Trainer(recipe, get_variant("se"), 0).agent
    x = torch.zeros(2, agent.x_shape[0])
    z = torch.zeros(2, agent.z_dim)
    edge = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]])
    inside = torch.tensor([[0.5, 0.0, 0.0, 0.0], [0.0, -0.5, 0.0, 0.0]])
    lq_edge, lq_inside = agent.log_q(x, z, edge), agent.log_q(x, z, inside)
    assert torch.isfinite(lq_edge).all()
    assert (lq_inside - lq_edge).max() < 8.0  # about 13 nats with the first build's 1e-6


def test_sac_log_q_min_bounds_the_discriminators_log_q_only_below(tmp_path):
    """``sac.log_q_min`` floors a stored action's log q (issue 16's next group); above it, and by
    default, log q is unchanged."""
    import torch

    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    def agent(*overrides):
        recipe = load_recipe(
            recipe_path("robot-push-simple", "sac"), profile="smoke", overrides=list(overrides)
        )
        return Trainer(recipe, get_variant("se"), 0).agent

    plain = agent()
    x = torch.zeros(3, plain.x_shape[0])
    z = torch.zeros(3, plain.z_dim)
    a = torch.tensor([[1.0, -1.0, 1.0, -1.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    lq = plain.log_q(x, z, a)
    floor = float(lq[0] + lq.max()) / 2  # the +-1 action scores lowest
    lq_floored = agent(f"sac.log_q_min={floor}").log_q(x, z, a)
    assert lq[0] < floor and lq_floored[0] == pytest.approx(floor)
    keep = lq > floor
    assert keep.any()
    assert torch.equal(lq[keep], lq_floored[keep])
