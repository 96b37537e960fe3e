"""Sections 1-3, training throughput: our TD3fD loop against SB3, the floor, and with +SE.

One interleaved set of arms: ours (``Trainer.train_episode``, TD3fD rlfd), Stable-Baselines3's TD3
with the same settings (1), the bare compute floors of ``floor.py`` (2), and TD3fD+SE / SACfD+SE
against their variants without SE, early in a run and with a replay of ``LATE_REPLAY_ROWS`` rows (3).

Lines 1 and 2 are judged against a floor that does TD3fD's own math: bare env steps plus our
``TD3fD.update`` on a fixed batch (2), and SB3's TD3 plus the time that extra math takes on top of
plain TD3's, measured as that floor over the plain-TD3 floor (1). Line 3 late in a run is judged
over the TD3fD arm plus the SE-Net's own multiply-adds: ``SENetMathArm`` runs, in bare torch on a
copy of the net, the very forwards (and training forwards and backwards) of the sizes the +SE arm
ran per env step, counted by a hook on its net in one untimed episode.
"""

from __future__ import annotations

import copy
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .arms import Arm, interleave, ratio_numbers, sum_ratio, time_ratio
from .checks import (
    FLOOR_TARGET,
    LATE_REPLAY_ROWS,
    SB3_TARGET,
    SE_LATE_TARGET,
    SE_TARGET,
    Check,
)
from .floor import FloorArm, UpdateFloorArm, update_matmul_work
from .settings import DOMAIN, SEED, Settings, configure_torch, load


class OursArm(Arm):
    """``Trainer.setup()`` then ``Trainer.train_episode()`` until the chunk's steps are done."""

    def __init__(self, agent: str, variant: str, s: Settings, run_dir: Path, replay_rows: int = 0):
        super().__init__()
        self.name = f"ours_{agent}_{variant}" + (f"_{replay_rows}" if replay_rows else "")
        self.agent, self.variant, self.s, self.run_dir = agent, variant, s, run_dir
        self.replay_rows = replay_rows
        self.reuse: list[float] = []
        self.se_calls: Counter | None = None  # (rows, training) -> SE-Net calls, when counted
        self.se_steps = 0

    def count_senet(self) -> None:
        """From now on, count the SE-Net's calls by size (a forward hook on its net) and run one
        untimed episode, so that ``se_calls`` / ``se_steps`` is its work per env step."""
        calls: Counter = Counter()
        self.se_calls = calls

        def hook(module, inputs, output) -> None:
            calls[(int(inputs[0].shape[0]), torch.is_grad_enabled())] += 1

        handle = self.trainer.explainer.net.register_forward_hook(hook)
        s0 = self.trainer.env_steps
        try:
            self.trainer.train_episode()
        finally:
            handle.remove()  # the timed chunks run without it
        self.se_steps = self.trainer.env_steps - s0
        self.se_per_step = {k: v / self.se_steps for k, v in calls.items()}

    def _prepare(self) -> None:
        from serlfd_cli.algorithm import Trainer
        from serlfd_cli.variants import get_variant

        recipe = load(self.agent, self.s)
        self.trainer = Trainer(recipe, get_variant(self.variant), SEED, demos=self.s.demos)
        self.trainer.setup()
        if self.replay_rows:
            from serlfd_cli.grid.estimate import grow_replay

            grow_replay(self.trainer.replay, self.replay_rows)
        tc = recipe.train
        self.extra.update(
            batch_size=tc.batch_size,
            updates_per_step=tc.updates_per_step,
            learning_starts=tc.initial_random_steps,
            pretrain_steps=tc.pretrain_steps,
            hidden=list(recipe.agent_config.hidden),
        )

    def _chunk(self, n: int) -> tuple[int, float]:
        tr = self.trainer
        s0 = tr.env_steps
        t0 = time.perf_counter()
        while tr.env_steps - s0 < n:
            metrics, _ = tr.train_episode()
            if "se_cache_reuse" in metrics:
                self.reuse.append(metrics["se_cache_reuse"])
        return tr.env_steps - s0, time.perf_counter() - t0

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        if self.reuse:
            out["se_cache_reuse_mean"] = float(np.mean(self.reuse))
        out["replay_rows"] = len(self.trainer.replay)
        return out

    def close(self) -> None:
        self.trainer.env.close()


class SB3Arm(Arm):
    """Stable-Baselines3 TD3 with the same settings; warm-up to learning_starts untimed."""

    name = "sb3_td3"

    def __init__(self, s: Settings):
        super().__init__()
        self.s = s

    def _prepare(self) -> None:
        import stable_baselines3
        from stable_baselines3 import TD3
        from stable_baselines3.common.noise import NormalActionNoise

        from serlfd_cli.envs import make_env

        recipe = load("td3", self.s)
        tc, c = recipe.train, recipe.td3
        self.env = make_env(DOMAIN)
        n_act = self.env.action_space.shape[0]
        self.model = TD3(
            "MlpPolicy",
            self.env,
            learning_rate=c.lr_actor,
            buffer_size=recipe.replay.capacity,
            learning_starts=tc.initial_random_steps,
            batch_size=tc.batch_size,
            tau=c.tau,
            gamma=recipe.replay.gamma,
            train_freq=1,
            gradient_steps=tc.updates_per_step,
            policy_delay=c.policy_delay,
            target_policy_noise=c.target_noise,
            target_noise_clip=c.target_noise_clip,
            action_noise=NormalActionNoise(np.zeros(n_act), 0.1 * np.ones(n_act)),
            policy_kwargs={"net_arch": list(c.hidden)},
            seed=SEED,
            device="cpu",
            verbose=0,
        )
        configure_torch()  # SB3's set_random_seed leaves threads alone; make sure anyway
        self.model.learn(total_timesteps=tc.initial_random_steps, log_interval=None)
        self.extra.update(
            version=stable_baselines3.__version__,
            batch_size=tc.batch_size,
            gradient_steps=tc.updates_per_step,
            learning_starts=tc.initial_random_steps,
            net_arch=list(c.hidden),
            action_noise="NormalActionNoise(sigma=0.1)",
        )

    def _chunk(self, n: int) -> tuple[int, float]:
        t0 = time.perf_counter()
        self.model.learn(total_timesteps=n, reset_num_timesteps=False, log_interval=None)
        return n, time.perf_counter() - t0

    def close(self) -> None:
        self.env.close()


def senet_macs(net) -> tuple[int, int]:
    """(multiply-adds of one row's forward through the SE-Net's head, of its first layer)."""
    layers = net._linears
    return sum(m.in_features * m.out_features for m in layers), layers[0].in_features * layers[
        0
    ].out_features


class SENetMathArm(Arm):
    """The SE-Net's own work per env step of a +SE arm, nothing around it: a copy of its net, in
    bare torch, runs the forwards (no grad) and the training forwards + backwards of every size
    the +SE arm ran per env step (``OursArm.count_senet``), on fixed random states."""

    def __init__(self, source: OursArm):
        super().__init__()
        self.name = f"senet_math_{source.name}"
        self.source = source

    def _prepare(self) -> None:
        src = self.source
        src.count_senet()
        self.net = copy.deepcopy(src.trainer.explainer.net)
        self.per_step = dict(src.se_per_step)
        self.owed = dict.fromkeys(self.per_step, 0.0)
        g = torch.Generator().manual_seed(0)
        shape = self.net.x_shape
        self.inputs = {rows: torch.randn(rows, *shape, generator=g) for rows, _ in self.per_step}
        row, first = senet_macs(self.net)
        fwd = sum(rows * n for (rows, grad), n in self.per_step.items())
        train = sum(rows * n for (rows, grad), n in self.per_step.items() if grad)
        self.macs_per_step = fwd * row + train * (2 * row - first)  # backward: weights, inputs
        self.extra.update(
            senet_calls_per_step=sum(self.per_step.values()),
            senet_rows_per_step=fwd,
            senet_training_rows_per_step=train,
            senet_macs_per_row=row,
            senet_macs_per_step=self.macs_per_step,
            counted_over_steps=src.se_steps,
        )

    def _chunk(self, n: int) -> tuple[int, float]:
        net, calls = self.net, []
        for key, rate in self.per_step.items():
            self.owed[key] += n * rate
            whole = int(self.owed[key])
            self.owed[key] -= whole
            calls += [key] * whole
        t0 = time.perf_counter()
        for rows, grad in calls:
            if grad:
                net(self.inputs[rows]).sum().backward()
            else:
                with torch.no_grad():
                    net(self.inputs[rows])
        return n, time.perf_counter() - t0


def run_throughput(s: Settings, tmp: Path, want: set[str], log) -> list[Check]:
    """Sections 1-3 in one interleaved set of arms."""
    arms: dict[str, Arm] = {"td3_rlfd": OursArm("td3", "rlfd", s, tmp / "td3_rlfd")}
    sb3_missing = None
    if "sb3" in want:
        try:
            import stable_baselines3  # noqa: F401

            arms["sb3"] = SB3Arm(s)
        except ImportError:
            sb3_missing = (
                "stable_baselines3 is not installed: pip install -e '.[bench]' (make bench does)"
            )
            log(f"  SB3 comparison skipped: {sb3_missing}")
    if "floor" in want:
        arms["floor"] = FloorArm(s)
        arms["floor_td3fd"] = UpdateFloorArm(s)
    if "se" in want:
        arms["td3_se"] = OursArm("td3", "se", s, tmp / "td3_se")
        arms["sac_rlfd"] = OursArm("sac", "rlfd", s, tmp / "sac_rlfd")
        arms["sac_se"] = OursArm("sac", "se", s, tmp / "sac_se")
        # later in a run: the same two TD3 arms with a replay of LATE_REPLAY_ROWS rows
        late = s.capacity // 4 if s.tiny else LATE_REPLAY_ROWS
        arms["td3_rlfd_late"] = OursArm("td3", "rlfd", s, tmp / "td3_rlfd_late", late)
        arms["td3_se_late"] = OursArm("td3", "se", s, tmp / "td3_se_late", late)
        arms["senet_math_late"] = SENetMathArm(arms["td3_se_late"])  # prepared after its source
    interleave(list(arms.values()), s, log)
    ours = arms["td3_rlfd"]
    checks = []
    if "sb3" in want:
        sb3_compares = (
            "time per env step of our TD3fD loop (rlfd, tracking off) over SB3's TD3 with the same "
            "nets, batch and updates, plus what TD3fD's own math adds to plain TD3's (the "
            "TD3fD-update floor's time per step minus the plain floor's): SB3 as if it did "
            "TD3fD's updates"
        )
        if sb3_missing or "floor" not in want:
            checks.append(
                Check(
                    "sb3",
                    "1 ours TD3fD vs SB3 TD3 + TD3fD's math (time)",
                    None,
                    SB3_TARGET,
                    "max",
                    "",
                    {},
                    skipped=sb3_missing or "needs the floor section (--sections sb3,floor)",
                    compares=sb3_compares,
                )
            )
        else:
            sb3, fl, fu = arms["sb3"], arms["floor"], arms["floor_td3fd"]
            parts = [(1.0, sb3), (1.0, fu), (-1.0, fl)]
            extra = fu.s_per_step - fl.s_per_step
            checks.append(
                Check(
                    "sb3",
                    "1 ours TD3fD vs SB3 TD3 + TD3fD's math (time)",
                    sum_ratio(ours, parts),
                    SB3_TARGET,
                    "max",
                    f"ours {1e3 * ours.s_per_step:.2f} vs SB3 {1e3 * sb3.s_per_step:.2f} + "
                    f"{1e3 * extra:.2f} ms/step; steps/s ours {ours.steps_per_s:.1f}, SB3 "
                    f"{sb3.steps_per_s:.1f} (SB3 over ours {time_ratio(sb3, ours):.3f}x)",
                    {
                        "ours": ours.summary(),
                        "sb3": sb3.summary(),
                        "td3fd_math_ms_per_step": 1e3 * extra,
                        "sb3_over_ours": time_ratio(sb3, ours),
                        **ratio_numbers(sb3, ours),
                    },
                    cpu_ratio=sum_ratio(ours, parts, cpu=True),
                    compares=sb3_compares,
                )
            )
    if "floor" in want:
        fl = arms["floor"]
        fu = arms["floor_td3fd"]
        work = {k: update_matmul_work(*fl.shapes, td3fd=k == "td3fd") for k in ("plain", "td3fd")}
        work["td3fd_over_plain"] = work["td3fd"] / work["plain"]
        checks.append(
            Check(
                "floor",
                "2 ours TD3fD vs bare env + TD3fD update (time)",
                time_ratio(ours, fu),
                FLOOR_TARGET,
                "max",
                f"ours {1e3 * ours.s_per_step:.2f} vs {1e3 * fu.s_per_step:.2f} ms/step; the "
                f"plain-TD3 floor {1e3 * fl.s_per_step:.2f} ms/step ({time_ratio(ours, fl):.3f}x); "
                f"TD3fD's matmuls {work['td3fd_over_plain']:.2f}x plain TD3's",
                {
                    "update_matmul_macs": work,
                    "ours": ours.summary(),
                    "floor": fl.summary(),
                    "floor_td3fd_update": fu.summary(),
                    **ratio_numbers(ours, fu),
                    "ours_over_plain_floor": time_ratio(ours, fl),
                    "td3fd_update_floor_over_plain_floor": time_ratio(fu, fl),
                },
                cpu_ratio=time_ratio(ours, fu, cpu=True),
                compares="time per env step of our TD3fD loop (rlfd, tracking off) over a floor "
                "doing TD3fD's own math and nothing around it: bare env steps with fixed random "
                "actions, each with our TD3fD.update on one fixed batch (no replay, batch "
                "building, acting or bookkeeping)",
            )
        )
    if "se" in want:
        for key, agent, suffix in (
            ("td3", "td3", ""),
            ("sac", "sac", ""),
            ("td3_late", "td3", "_late"),
        ):
            base, se = arms[f"{agent}_rlfd{suffix}"], arms[f"{agent}_se{suffix}"]
            label = agent.upper()
            rows = se.summary()["replay_rows"]
            reuse = se.summary().get("se_cache_reuse_mean", float("nan"))
            numbers = {"with_se": se.summary(), "without_se": base.summary()}
            if suffix:  # late: over the arm without SE plus the SE-Net's own multiply-adds
                math_arm = arms[f"senet_math{suffix}"]
                parts = [(1.0, base), (1.0, math_arm)]
                ratio, cpu = sum_ratio(se, parts), sum_ratio(se, parts, cpu=True)
                macs = math_arm.macs_per_step
                rate = macs / math_arm.s_per_step / 1e9 if math_arm.steps else float("nan")
                detail = (
                    f"+SE {1e3 * se.s_per_step:.2f} vs {1e3 * base.s_per_step:.2f} + SE-Net "
                    f"{1e3 * math_arm.s_per_step:.2f} ms/step ({macs / 1e6:.0f} M MACs a step, "
                    f"{rate:.1f} G MAC/s); replay {rows:,} rows, {100 * reuse:.0f}% of window "
                    "states remembered"
                )
                numbers.update(
                    senet_math=math_arm.summary(),
                    se_over_without=time_ratio(se, base),
                    **ratio_numbers(se, base),
                )
                target = SE_LATE_TARGET
                compares = (
                    f"time per env step of TD3fD+SE with a {rows:,}-row replay over TD3fD's with "
                    "the same replay plus the SE-Net's own multiply-adds per env step (its "
                    "forwards, and its training forwards and backwards, of the sizes +SE ran, "
                    "in bare torch): what +SE costs beyond the SE-Net's math"
                )
            else:
                ratio, cpu = time_ratio(se, base), time_ratio(se, base, cpu=True)
                detail = (
                    f"+SE {se.steps_per_s:.1f} vs {base.steps_per_s:.1f} steps/s; replay "
                    f"{rows:,} rows, {100 * reuse:.0f}% of window states remembered"
                )
                numbers.update(ratio_numbers(se, base))
                target = SE_TARGET
                compares = (
                    f"time per env step of {label}fD+SE over {label}fD early in a run ({rows:,} "
                    "replay rows), the same recipe and seed, tracking off"
                )
            checks.append(
                Check(
                    f"se_{key}",
                    f"3 {label}fD+SE vs {label}fD + SE-Net math, {rows:,} rows (time)"
                    if suffix
                    else f"3 {label}fD+SE vs {label}fD (time/step)",
                    ratio,
                    target,
                    "max",
                    detail,
                    numbers,
                    cpu_ratio=cpu,
                    compares=compares,
                )
            )
    return checks
