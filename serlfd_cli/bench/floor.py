"""Section 2's floors: the env steps and TD3 updates of a run with nothing around them.

``FloorArm`` is the target's floor: a bare env step with an action from a fixed random array and
``updates_per_step`` bare torch TD3 updates (twin critic + actor, fused Adam) on fixed tensors of
the batch's shapes. ``UpdateFloorArm`` (no target) swaps in our own ``TD3fD.update`` on one fixed
batch, which splits the gap into the update's extra math and the framework around it.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from .arms import Arm
from .settings import DOMAIN, SEED, Settings, load


def _mlp_macs(dims: list[int]) -> int:
    """Multiply-adds of one row through a dense MLP with these layer widths."""
    return sum(a * b for a, b in zip(dims[:-1], dims[1:], strict=True))


def update_matmul_work(
    obs_dim: int, act_dim: int, hidden: list[int], batch: int, td3fd: bool
) -> float:
    """Multiply-adds in the matmuls of one TD3 update, averaged over a policy delay of 2.

    Forward passes count one row's MACs per row; a backward counts the weight gradients of every
    layer and the input gradients of every layer but an input that needs none. Plain TD3 (the
    floor): the targets over B next states, the twin critic's step, the actor's step every other
    update (stock autograd, so it also computes Q1's weight gradients, which are thrown away).
    Our TD3fD (``td3fd``) adds the n-step half of the targets (2B next states) and, on the
    updates without an actor step, the actor loss for the priorities (actor and Q1 forward); its
    actor step skips Q1's weight gradients. ``tests/test_bench.py`` checks both counts against
    torch's FLOP counter on the two arms' updates.
    """
    actor = _mlp_macs([obs_dim, *hidden, act_dim])
    actor_in = obs_dim * hidden[0]
    critic = _mlp_macs([obs_dim + act_dim, *hidden, 1])
    critic_in = (obs_dim + act_dim) * hidden[0]
    targets = (2 if td3fd else 1) * batch * (actor + 2 * critic)
    critic_step = batch * 2 * critic + batch * 2 * (2 * critic - critic_in)
    # the actor step: actor and Q1 forward; Q1's input gradient; the actor's weight and input grads
    actor_step = batch * (actor + critic + critic + actor + actor - actor_in)
    if not td3fd:
        actor_step += batch * critic
    priorities = batch * (actor + critic) if td3fd else 0
    return targets + critic_step + (actor_step + priorities) / 2


class FloorArm(Arm):
    """Bare env steps plus ``updates_per_step`` bare torch TD3 updates on fixed tensors."""

    name = "floor"

    def __init__(self, s: Settings):
        super().__init__()
        self.s = s

    def _prepare(self) -> None:
        from torch import nn

        from serlfd_cli.envs import make_env

        recipe = load("td3", self.s)
        tc, c = recipe.train, recipe.td3
        self.env = make_env(DOMAIN)
        obs_dim = self.env.observation_space.shape[0]
        act_dim = self.env.action_space.shape[0]
        self.ups, self.delay, self.tau, self.gamma = (
            tc.updates_per_step,
            c.policy_delay,
            c.tau,
            recipe.replay.gamma,
        )
        self.noise, self.noise_clip = c.target_noise, c.target_noise_clip

        def mlp(i: int, o: int) -> nn.Sequential:
            dims = [i, *c.hidden, o]
            layers: list[nn.Module] = []
            for k in range(len(dims) - 1):
                layers += [nn.Linear(dims[k], dims[k + 1]), nn.ReLU()]
            return nn.Sequential(*layers[:-1])

        torch.manual_seed(SEED)
        self.actor = nn.Sequential(mlp(obs_dim, act_dim), nn.Tanh())
        self.q1, self.q2 = mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)
        import copy

        self.actor_t, self.q1_t, self.q2_t = (
            copy.deepcopy(m).requires_grad_(False) for m in (self.actor, self.q1, self.q2)
        )
        self.opt_a = torch.optim.Adam(self.actor.parameters(), lr=c.lr_actor, fused=True)
        self.opt_c = torch.optim.Adam(
            [*self.q1.parameters(), *self.q2.parameters()], lr=c.lr_critic, fused=True
        )
        B = tc.batch_size
        self.shapes = (obs_dim, act_dim, list(c.hidden), B)  # for update_matmul_work
        g = torch.Generator().manual_seed(SEED)
        self.o = torch.randn(B, obs_dim, generator=g)
        self.a = torch.rand(B, act_dim, generator=g) * 2 - 1
        self.r = -torch.rand(B, 1, generator=g)
        self.o2 = torch.randn(B, obs_dim, generator=g)
        self.d = (torch.rand(B, 1, generator=g) < 0.02).float()
        self.n_updates = 0
        rng = np.random.default_rng(SEED)
        self.actions = rng.uniform(-1, 1, (4096, act_dim)).astype(np.float32)
        self.env.reset(seed=SEED)
        self.extra.update(
            batch_size=B,
            updates_per_step=self.ups,
            hidden=list(c.hidden),
            adam="fused",
            note="plain TD3 (1-step targets, actor every policy_delay), fixed random batch; "
            "env actions from a fixed random array",
        )

    def _update(self) -> None:
        self.n_updates += 1
        with torch.no_grad():
            noise = (torch.randn_like(self.a) * self.noise).clamp(-self.noise_clip, self.noise_clip)
            a2 = (self.actor_t(self.o2) + noise).clamp(-1.0, 1.0)
            oa2 = torch.cat([self.o2, a2], 1)
            y = self.r + self.gamma * (1 - self.d) * torch.min(self.q1_t(oa2), self.q2_t(oa2))
        oa = torch.cat([self.o, self.a], 1)
        loss = ((self.q1(oa) - y) ** 2).mean() + ((self.q2(oa) - y) ** 2).mean()
        self.opt_c.zero_grad(set_to_none=True)
        loss.backward()
        self.opt_c.step()
        if self.n_updates % self.delay == 0:
            actor_loss = -self.q1(torch.cat([self.o, self.actor(self.o)], 1)).mean()
            self.opt_a.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.opt_a.step()
            with torch.no_grad():
                for src, dst in (
                    (self.actor, self.actor_t),
                    (self.q1, self.q1_t),
                    (self.q2, self.q2_t),
                ):
                    torch._foreach_lerp_(list(dst.parameters()), list(src.parameters()), self.tau)

    def _chunk(self, n: int) -> tuple[int, float]:
        env, acts = self.env, self.actions
        t0 = time.perf_counter()
        for i in range(n):
            _, _, term, trunc, _ = env.step(acts[(self.steps + i) % len(acts)])
            if term or trunc:
                env.reset()
            for _ in range(self.ups):
                self._update()
        return n, time.perf_counter() - t0

    def close(self) -> None:
        self.env.close()


class UpdateFloorArm(FloorArm):
    """Informative, no target: bare env steps plus our own ``TD3fD.update`` on one fixed batch.

    The same update math as our loop (1-step and n-step targets, priorities from the actor loss
    every update) without the replay, the batch building, acting and the episode bookkeeping, so
    ours / this = our framework's overhead, and this / the plain floor = what the TD3fD update
    costs over plain TD3.
    """

    name = "floor_td3fd_update"

    def _prepare(self) -> None:
        from serlfd_cli.agents import AgentBatch, TD3fD
        from serlfd_cli.envs import make_env

        recipe = load("td3", self.s)
        tc = recipe.train
        self.env = make_env(DOMAIN)
        n_pred = len(self.env.unwrapped.predicate_names)
        x_dim = self.env.observation_space.shape[0] - n_pred
        self.ups = tc.updates_per_step
        self.agent = TD3fD(
            recipe.td3,
            (x_dim,),
            n_pred,
            self.env.action_space,
            "cpu",
            torch.Generator().manual_seed(SEED),
        )
        B, rng = tc.batch_size, np.random.default_rng(SEED)

        def f(*shape):
            return rng.normal(size=shape).astype(np.float32)

        def z():
            return rng.choice([-1.0, 1.0], size=(B, n_pred)).astype(np.float32)

        self.batch = AgentBatch.from_numpy(
            {
                "x": f(B, x_dim),
                "z": z(),
                "a": rng.uniform(-1, 1, (B, 4)).astype(np.float32),
                "r1": -rng.random(B).astype(np.float32),
                "x1": f(B, x_dim),
                "z1": z(),
                "done1": (rng.random(B) < 0.02).astype(np.float32),
                "rn": -3 * rng.random(B).astype(np.float32),
                "xn": f(B, x_dim),
                "zn": z(),
                "donen": (rng.random(B) < 0.02).astype(np.float32),
                "gamma_1": np.full(B, recipe.replay.gamma, np.float32),
                "gamma_n": (recipe.replay.gamma ** rng.integers(1, 6, B)).astype(np.float32),
                "weights": rng.uniform(0.2, 1.0, B).astype(np.float32),
                "is_demo": rng.random(B) < 0.1,
            }
        )
        self.actions = rng.uniform(-1, 1, (4096, 4)).astype(np.float32)
        self.env.reset(seed=SEED)
        self.extra.update(
            batch_size=B,
            updates_per_step=self.ups,
            hidden=list(recipe.td3.hidden),
            note="TD3fD.update on a fixed batch + env step (no replay, batch building, acting)",
        )

    def _update(self) -> None:
        self.agent.update(self.batch)
