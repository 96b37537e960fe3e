"""The hot-path shortcuts give bit-identical results to the plain PyTorch / numpy code they replace.

Each shortcut (scripts/bench.py measures what it saves) is checked against the stock path it
stands for: the fused-Adam fast step, critic weights frozen during the actor loss, the MLP and
SE-Net forwards that bypass ``nn.Module.__call__``, the twin critic's shared input, and replay
state dicts handed out as memory-sharing tensors.
"""

from __future__ import annotations

import copy
import io

import gymnasium
import numpy as np
import pytest
import torch

from serlfd_cli.agents import AgentBatch, SACConfig, SACfD, TD3Config, TD3fD
from serlfd_cli.agents.base import _fast_adam_ok, adam_step, frozen_copy, no_param_grads, zero_grads
from serlfd_cli.agents.networks import MLP, TwinCritic
from serlfd_cli.algorithm.replay import OutcomeBuffer, PrioritizedReplay, ReplayConfig
from serlfd_cli.explain.senet import SENet, SENetConfig

torch.set_num_threads(1)
BOX = gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float32)


def _mlps(seed: int = 0) -> tuple[torch.nn.Module, torch.nn.Module]:
    torch.manual_seed(seed)
    a = torch.nn.Sequential(MLP(7, 3, (16, 8)), MLP(3, 2, (5,)))
    return a, copy.deepcopy(a)


def test_adam_step_is_bitwise_the_stock_fused_step():
    a, b = _mlps()
    opt_a = torch.optim.Adam(a.parameters(), lr=1e-2, weight_decay=1e-5, fused=True)
    opt_b = torch.optim.Adam(b.parameters(), lr=1e-2, weight_decay=1e-5, fused=True)
    g = torch.Generator().manual_seed(1)
    for step in range(6):
        x = torch.randn(32, 7, generator=g)
        for net, opt in ((a, opt_a), (b, opt_b)):
            opt.zero_grad(set_to_none=True) if net is a else zero_grads(opt)
            net(x).pow(2).mean().backward()
        assert _fast_adam_ok(opt_b) == (step > 0)  # the first step creates the state: stock path
        opt_a.step()
        adam_step(opt_b)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q)
    sa, sb = opt_a.state_dict(), opt_b.state_dict()
    for k in sa["state"]:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(sa["state"][k][name], sb["state"][k][name])


def test_adam_step_falls_back_to_the_stock_step_when_it_must():
    a, _ = _mlps()
    opt = torch.optim.Adam(a.parameters(), lr=1e-2, fused=True)
    a(torch.randn(4, 7)).sum().backward()
    adam_step(opt)
    calls = []
    opt.register_step_post_hook(lambda *args: calls.append(1))
    assert not _fast_adam_ok(opt)
    adam_step(opt)
    assert calls == [1]
    assert not _fast_adam_ok(torch.optim.Adam(a.parameters(), lr=1e-2, amsgrad=True))
    assert not _fast_adam_ok(torch.optim.SGD(a.parameters(), lr=1e-2))


def test_no_param_grads_gives_the_same_actor_gradient_and_restores_requires_grad():
    torch.manual_seed(0)
    critic, actor = MLP(6, 1, (16,)), MLP(4, 2, (8,))
    x = torch.randn(10, 4)
    grads = []
    for freeze in (False, True):
        actor.zero_grad(set_to_none=True)
        critic.zero_grad(set_to_none=True)
        params = list(critic.parameters())
        if freeze:
            with no_param_grads(params):
                critic(torch.cat([x, actor(x)], 1)).mean().backward()
            assert all(p.grad is None for p in params)
        else:
            critic(torch.cat([x, actor(x)], 1)).mean().backward()
        grads.append([p.grad.clone() for p in actor.parameters()])
    for g1, g2 in zip(*grads, strict=True):
        assert torch.equal(g1, g2)
    assert all(p.requires_grad for p in critic.parameters())
    with pytest.raises(RuntimeError), no_param_grads(list(critic.parameters())):
        raise RuntimeError("boom")
    assert all(p.requires_grad for p in critic.parameters())


def test_mlp_forward_equals_its_sequential_and_copies_use_their_own_layers():
    torch.manual_seed(0)
    mlp = MLP(5, 2, (7, 3))
    x = torch.randn(9, 5)
    assert torch.equal(mlp(x), mlp.net(x))
    target = frozen_copy(mlp)
    assert target._linears[0] is target.net[0] and target._linears[0] is not mlp.net[0]
    with torch.no_grad():
        target.net[0].weight.add_(1.0)
    assert torch.equal(target(x), target.net(x))
    assert not torch.equal(target(x), mlp(x))


def test_twin_critic_shared_input_equals_the_two_heads_called_alone():
    torch.manual_seed(0)
    twin = TwinCritic((6,), 3, 2, (16, 8))
    x, z, a = torch.randn(5, 6), torch.randn(5, 3), torch.randn(5, 2)
    q1, q2 = twin(x, z, a)
    assert torch.equal(q1, twin.q1(x, z, a)) and torch.equal(q2, twin.q2(x, z, a))


def test_senet_forward_equals_its_head():
    net = SENet((12,), 4, SENetConfig(hidden=(16, 8)), torch.Generator().manual_seed(0))
    x = torch.randn(7, 12)
    assert torch.equal(net(x), net.head(x))


def test_senet_frames_forward_is_the_plain_scaling_and_leaves_its_input_alone():
    net = SENet((9, 36, 100), 4, SENetConfig(hidden=(16, 8)), torch.Generator().manual_seed(0))
    frames = torch.randint(0, 256, (17, 9, 36, 100), dtype=torch.uint8)
    as_float = frames.float()
    with torch.no_grad():
        plain = net.head(net.encoder(frames.float() / 255.0))
        assert torch.equal(net(frames), plain)
        assert torch.equal(net(as_float), plain)
    assert torch.equal(as_float, frames.float())  # a float input is not scaled in place


@pytest.mark.parametrize(
    "cls, cfg", [(TD3fD, TD3Config(hidden=(32, 16))), (SACfD, SACConfig(hidden=(32, 16)))]
)
def test_agent_checkpoint_round_trip_after_fast_updates(cls, cfg):
    rng = np.random.default_rng(0)

    def batch() -> AgentBatch:
        B = 16
        return AgentBatch.from_numpy(
            {
                "x": rng.normal(size=(B, 6)).astype(np.float32),
                "z": rng.normal(size=(B, 2)).astype(np.float32),
                "a": rng.uniform(-1, 1, (B, 4)).astype(np.float32),
                "r1": rng.normal(size=B),
                "x1": rng.normal(size=(B, 6)).astype(np.float32),
                "z1": rng.normal(size=(B, 2)).astype(np.float32),
                "done1": np.zeros(B, np.float32),
                "rn": rng.normal(size=B),
                "xn": rng.normal(size=(B, 6)).astype(np.float32),
                "zn": rng.normal(size=(B, 2)).astype(np.float32),
                "donen": np.zeros(B, np.float32),
                "gamma_1": np.full(B, 0.99, np.float32),
                "gamma_n": np.full(B, 0.95),
                "weights": np.ones(B),
                "is_demo": np.zeros(B, bool),
            }
        )

    a = cls(cfg, (6,), 2, BOX, "cpu", torch.Generator().manual_seed(3))
    for _ in range(5):
        a.update(batch())
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = cls(cfg, (6,), 2, BOX, "cpu", torch.Generator().manual_seed(99))
    b.load_state_dict(torch.load(buf, weights_only=False))
    for _ in range(4):
        bt = batch()
        (ma, pa), (mb, pb) = a.update(bt), b.update(bt)
        assert ma == mb and np.array_equal(pa, pb)


def _replay(capacity: int = 300) -> PrioritizedReplay:
    rb = PrioritizedReplay(
        ReplayConfig(capacity=capacity, n_step=3),
        (5,),
        np.float32,
        2,
        (4,),
        np.float32,
        rng=np.random.default_rng(0),
    )
    g = np.random.default_rng(1)
    for _ in range(4):
        T = 20
        rb.add_episode(
            x=g.normal(size=(T, 5)),
            p=np.ones((T, 2)),
            a=g.uniform(-1, 1, (T, 4)),
            r=g.normal(size=T),
            x2=g.normal(size=(T, 5)),
            p2=np.ones((T, 2)),
            terminated=np.zeros(T, bool),
        )
    s = rb.sample(8)
    rb.update_priorities(s.idx, g.random(8))
    return rb


def test_replay_state_dict_shares_memory_and_round_trips_through_torch_save():
    a = _replay()
    state = a.state_dict()
    assert isinstance(state["arrays"]["x"], torch.Tensor)
    assert np.shares_memory(np.asarray(state["arrays"]["x"]), a.x)
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    b = _replay()
    b.load_state_dict(torch.load(buf, weights_only=False))
    np.testing.assert_array_equal(a.tree._sum, b.tree._sum)
    a.rng, b.rng = np.random.default_rng(5), np.random.default_rng(5)
    sa, sb = a.sample(16), b.sample(16)
    np.testing.assert_array_equal(sa.idx, sb.idx)
    np.testing.assert_array_equal(sa.weights, sb.weights)
    # a state made of numpy arrays (checkpoints written before) still loads
    old = {
        **state,
        "priorities": np.asarray(state["priorities"]).copy(),
        "arrays": {k: np.asarray(v).copy() for k, v in state["arrays"].items()},
    }
    c = _replay()
    c.load_state_dict(old)
    np.testing.assert_array_equal(c.x, a.x)


def test_outcome_state_dict_is_tensors_and_round_trips():
    a = OutcomeBuffer(50, (3,), np.float32, 2, (4,), np.float32, rng=np.random.default_rng(0))
    a.add_episode(
        np.ones((10, 3)),
        np.ones((10, 2)),
        np.zeros((10, 4)),
        np.zeros(10),
        np.ones((10, 3)),
        np.ones((10, 2)),
    )
    state = a.state_dict()
    assert all(isinstance(v, torch.Tensor) for v in state["arrays"].values())
    b = OutcomeBuffer(50, (3,), np.float32, 2, (4,), np.float32, rng=np.random.default_rng(0))
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    b.load_state_dict(torch.load(buf, weights_only=False))
    assert len(b) == 10
    np.testing.assert_array_equal(b.x, a.x)


# --- the whole loop: a seed's metric history, pinned ----------------------------------------------
# Three smoke episodes of seed 5, in portable numerics (serlfd_cli.system.numerics), one thread, compared
# bit for bit: any CPU with AVX2 and FMA must give these very numbers with the same torch and MKL.
# Re-pinned once for issue 38 (portable mode moves every fp32 number once); each later CI run on
# another CPU is the cross-machine check. The machine that made them:
PINNED_ON = (
    "AMD EPYC (AuthenticAMD; avx2 fma f16c, no AVX-512), portable numerics, 1 thread, "
    "torch 2.13.0+cpu, oneMKL 2024.2 (MKL_CBWR=AVX2,STRICT), numpy 2.4.6, pybullet 3.2.7; "
    "2026-12-25"
)
PINNED_HISTORIES = {
    ("robot-push-simple", "td3", "se"): {
        "score": (3.2131710611671416e-05, 0.47013919760513223, 1.3627842980789509),
        "critic_loss": (3020.706018066406, 2623.8036865234376, 2195.5771926879884),
        "se_loss": (2.429429769515991, 2.4739396572113037, 2.444060802459717),
        "env_steps": (30.0, 40.0, 50.0),
    },
    ("robot-push-simple", "td3", "gan-gcl-potential"): {
        "score": (-6.284643646603527e-05, 0.00015835684067377898, -0.0001258890880984076),
        "critic_loss": (164.51311187744142, 137.7241226196289, 98.47634658813476),
        "se_loss": (2.4873757362365723, 2.4988605976104736, 2.454246759414673),
    },
    ("robot-push-simple", "sac", "se-nrs"): {
        "score": (0.34859348949690117, 0.00017983202889038097, -9.096684035203584e-05),
        "critic_loss": (2941.5226348876954, 4155.367041015625, 3971.59423828125),
        "se_loss": (3.088043689727783, 2.8855271339416504, 2.7764127254486084),
    },
    ("pacman", "sql", "se"): {
        "critic_loss": (0.09314494738355279, 0.04384574609187742, 0.026590053706119457),
        "se_loss": (1.922039270401001, 1.9365335702896118, 2.291553258895874),
        "env_steps": (43.0, 58.0, 73.0),
    },
}


def test_the_tests_run_in_portable_numerics():
    from serlfd_cli.system import numerics

    assert numerics.mode() == "portable" and numerics.effective() == []
    assert torch.backends.cpu.get_cpu_capability() == "AVX2"


@pytest.mark.parametrize("domain, agent, variant", sorted(PINNED_HISTORIES))
def test_a_seed_gives_the_pinned_metric_history_bit_for_bit(tmp_path, domain, agent, variant):
    from serlfd_cli.grid.train import train
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    recipe = load_recipe(
        recipe_path(domain, agent), profile="smoke", overrides=["train.episodes=3"]
    )
    rows = []
    flush = torch.set_flush_denormal(True)  # as every run does (grid/runner.py)
    try:
        train(recipe, get_variant(variant), 5, tmp_path, progress=lambda ep, m: rows.append(m))
    finally:
        torch.set_flush_denormal(False)
    assert flush
    for key, pinned in PINNED_HISTORIES[(domain, agent, variant)].items():
        got = tuple(row[key] for row in rows)
        assert got == pinned, f"{key}: {got} here, {pinned} on {PINNED_ON}"


# --- the SE-Net's utilities of replay rows, remembered within an episode ----------------------------
@pytest.mark.parametrize(
    "x_shape, layout",
    [((25,), None), ((9, 36, 100), torch.contiguous_format), ((9, 36, 100), torch.channels_last)],
)
def test_senet_rows_are_bitwise_the_same_in_any_batch_of_min_rows_or_more(x_shape, layout):
    from serlfd_cli.explain.utility_cache import MIN_ROWS

    g = torch.Generator().manual_seed(0)
    net = SENet(x_shape, 6, SENetConfig(), g)
    if layout is not None:  # runs put every convolutional network channels-last
        net.to(memory_format=layout)
    n = 200 if len(x_shape) == 1 else 48
    x = torch.randn(n, *x_shape, generator=g) * 3
    if len(x_shape) == 3:
        x = (x.abs() * 40).clamp(0, 255).to(torch.uint8)
    with torch.no_grad():
        whole = net(x)
        for m in (MIN_ROWS, MIN_ROWS + 1, 33, n - 1):
            rows = torch.randperm(n, generator=g)[:m]
            assert torch.equal(net(x[rows]), whole[rows]), m


def test_remembered_utilities_of_two_fields_in_one_call_are_the_net_on_each_row():
    from serlfd_cli.explain.utility_cache import ReplayUtilities

    rng = np.random.default_rng(0)
    replay = PrioritizedReplay(
        ReplayConfig(capacity=64), (12,), np.float32, 2, (3,), np.float32, rng
    )
    n = 40
    x = rng.normal(size=(n, 12)).astype(np.float32)
    x2 = rng.normal(size=(n, 12)).astype(np.float32)
    end = np.zeros(n, bool)
    end[-1] = True
    p, a = np.ones((n, 2), np.float32), np.zeros((n, 3), np.float32)
    replay.add_episode(x, p, a, np.zeros(n), x2, p, end)
    net = SENet((12,), 4, SENetConfig(hidden=(16, 8)), torch.Generator().manual_seed(0))
    cache = ReplayUtilities(replay, lambda t: net(t).detach(), list(net.parameters()), "cpu")
    with torch.no_grad():
        whole = {"x": net(torch.as_tensor(x)), "x2": net(torch.as_tensor(x2))}
    for rows_x, rows_x2 in ((np.array([3, 1, 3]), np.array([5])), (np.arange(30), np.arange(9))):
        u_x, u_x2 = cache(("x", rows_x), ("x2", rows_x2))
        assert torch.equal(u_x, whole["x"][rows_x]) and torch.equal(u_x2, whole["x2"][rows_x2])
    assert cache.computed == 30 + 9 and cache.asked == 3 + 1 + 30 + 9
    with pytest.raises(ValueError, match="each field once"):
        cache(("x", rows_x), ("x", rows_x2))


@pytest.mark.parametrize(
    "domain, agent, variant, profile",
    [
        ("robot-push-simple", "td3", "se", "paper"),
        ("robot-push-simple", "td3", "gan-gcl-potential", "paper"),
        ("robot-push", "sac", "se-nrs", "paper"),
        ("pacman", "sql", "se", "smoke"),
    ],
)
def test_remembered_utilities_leave_every_metric_of_a_run_unchanged(
    tmp_path, domain, agent, variant, profile
):
    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    overrides = ["tracking.rerun_every=0"]
    if profile == "paper":  # the paper's batch of 64, a short start
        overrides += ["train.initial_random_steps=200", "train.pretrain_steps=10"]
    histories = []
    for remember in (True, False):
        recipe = load_recipe(recipe_path(domain, agent), profile=profile, overrides=overrides)
        trainer = Trainer(recipe, get_variant(variant), 3)
        if not remember:
            trainer.batches.utilities = None
        trainer.setup()
        rows = [trainer.train_episode()[0] for _ in range(3)]
        for row in rows:
            row.pop("steps_per_second")
            reuse = row.pop("se_cache_reuse", None)
            assert (reuse is not None) == remember
        histories.append(rows)
    assert histories[0] == histories[1]


def test_a_run_puts_its_convolutional_networks_channels_last():
    """Pacman's CNNs (the Q-network, its target and the SE-Net) go channels-last, where oneDNN's
    first convolution is fastest (``scripts/bench_pacman_layout.py``), and reorder their frames
    to match. (The robot has no convolution: its pinned histories above guard its bits.)"""
    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    def convs(module):
        return [m for m in module.modules() if isinstance(m, torch.nn.Conv2d)]

    pacman = Trainer(load_recipe(recipe_path("pacman", "sql"), "smoke"), get_variant("se"), 1)
    nets = [*pacman.agent._nets.values(), pacman.explainer.net]
    assert all(convs(n) for n in nets)
    for conv in (c for n in nets for c in convs(n)):
        assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    frames = torch.zeros(2, *pacman.x_shape, dtype=torch.uint8)
    seen = []
    first = convs(pacman.explainer.net)[0]
    handle = first.register_forward_pre_hook(lambda m, args: seen.append(args[0]))
    with torch.no_grad():
        pacman.explainer.net(frames)
    handle.remove()
    assert seen[0].is_contiguous(memory_format=torch.channels_last)


def test_a_checkpoint_with_nchw_adam_moments_resumes_with_them_in_the_weights_layout():
    """A Pacman checkpoint written while the convolutions were NCHW: its Adam moments come back
    in the channels-last layout of their weights (fused Adam pairs them by memory position)."""
    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    def trainer():
        recipe = load_recipe(recipe_path("pacman", "sql"), "smoke", ["train.episodes=1"])
        tr = Trainer(recipe, get_variant("se"), 1)
        tr.setup()
        return tr

    first = trainer()
    first.train_episode()
    state = first.state_dict()
    moments = 0
    for opt in state["agent"]["optims"].values():  # as an NCHW run would have saved them
        for st in opt["state"].values():
            for k, v in st.items():
                if isinstance(v, torch.Tensor) and v.ndim == 4:
                    st[k], moments = v.contiguous(), moments + 1
    assert moments
    resumed = trainer()
    resumed.load_state_dict(copy.deepcopy(state))
    for opt in resumed.agent._optims.values():
        for p, st in opt.state.items():
            for k in ("exp_avg", "exp_avg_sq"):
                assert st[k].stride() == p.stride()
    q = first.agent._optims["q"]
    for p, p2 in zip(
        q.param_groups[0]["params"],
        resumed.agent._optims["q"].param_groups[0]["params"],
        strict=True,
    ):
        assert torch.equal(q.state[p]["exp_avg"], resumed.agent._optims["q"].state[p2]["exp_avg"])
