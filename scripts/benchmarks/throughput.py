"""Sections 1-3, training throughput: our TD3fD loop against SB3, the floor, and with +SE.

One interleaved set of arms: ours (``Trainer.train_episode``, TD3fD rlfd), Stable-Baselines3's TD3
with the same settings (1), the bare compute floors of ``floor.py`` (2), and TD3fD+SE / SACfD+SE
against their variants without SE, early in a run and with a replay of ``LATE_REPLAY_ROWS`` rows (3).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .arms import Arm, interleave, ratio_numbers, time_ratio
from .checks import FLOOR_TARGET, LATE_REPLAY_ROWS, SB3_TARGET, SE_TARGET, Check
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

    def _prepare(self) -> None:
        from serlfd_cli.trainer import Trainer
        from serlfd_cli.variants import get_variant

        recipe = load(self.agent, self.s)
        self.trainer = Trainer(
            recipe, get_variant(self.variant), SEED, self.run_dir, demos=self.s.demos
        )
        self.trainer.setup()
        if self.replay_rows:
            from serlfd_cli.estimate import grow_replay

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
            gamma=c.gamma,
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
    interleave(list(arms.values()), s, log)
    ours = arms["td3_rlfd"]
    checks = []
    if "sb3" in want:
        if sb3_missing:
            checks.append(
                Check(
                    "sb3",
                    "1 ours TD3fD vs SB3 TD3 (steps/s)",
                    None,
                    SB3_TARGET,
                    "min",
                    "",
                    {},
                    skipped=sb3_missing,
                )
            )
        else:
            sb3 = arms["sb3"]
            checks.append(
                Check(
                    "sb3",
                    "1 ours TD3fD vs SB3 TD3 (steps/s)",
                    time_ratio(sb3, ours),
                    SB3_TARGET,
                    "min",
                    f"ours {ours.steps_per_s:.1f} vs SB3 {sb3.steps_per_s:.1f} steps/s",
                    {"ours": ours.summary(), "sb3": sb3.summary(), **ratio_numbers(sb3, ours)},
                    cpu_ratio=time_ratio(sb3, ours, cpu=True),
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
                "2 ours TD3fD vs bare floor (time/step)",
                time_ratio(ours, fl),
                FLOOR_TARGET,
                "max",
                f"ours {1e3 * ours.s_per_step:.2f} vs floor {1e3 * fl.s_per_step:.2f} ms/step; "
                f"bare env + our TD3fD update {1e3 * fu.s_per_step:.2f} ms/step; TD3fD's "
                f"matmuls {work['td3fd_over_plain']:.2f}x plain TD3's",
                {
                    "update_matmul_macs": work,
                    "ours": ours.summary(),
                    "floor": fl.summary(),
                    "floor_td3fd_update": fu.summary(),
                    **ratio_numbers(ours, fl),
                    "ours_over_td3fd_update_floor": time_ratio(ours, fu),
                    "td3fd_update_floor_over_plain_floor": time_ratio(fu, fl),
                },
                cpu_ratio=time_ratio(ours, fl, cpu=True),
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
            checks.append(
                Check(
                    f"se_{key}",
                    f"3 {label}fD+SE vs {label}fD (time/step)"
                    + (f", {rows:,} rows" if suffix else ""),
                    time_ratio(se, base),
                    SE_TARGET,
                    "max",
                    f"+SE {se.steps_per_s:.1f} vs {base.steps_per_s:.1f} steps/s; replay "
                    f"{rows:,} rows, {100 * reuse:.0f}% of window states remembered",
                    {
                        "with_se": se.summary(),
                        "without_se": base.summary(),
                        **ratio_numbers(se, base),
                    },
                    cpu_ratio=time_ratio(se, base, cpu=True),
                )
            )
    return checks
