"""Headless env steps per second with random actions, for every registered domain.

    python scripts/bench_env.py [--steps 2000] [--seed 0]

For the robot domains it also times the bare work of one step, the IK + motor command and the
physics substeps (no observation, predicates or reward), and prints how much of a step that is.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def bench_env(env_id: str, steps: int, seed: int) -> dict:
    from serlfd_cli.envs import make_env

    env = make_env(env_id)
    try:
        rng = np.random.default_rng(seed)
        env.action_space.seed(seed)
        env.reset(seed=seed)
        episodes = 1
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset(seed=int(rng.integers(2**31 - 1)))
                episodes += 1
        elapsed = time.perf_counter() - t0
        row = {"id": env_id, "steps_per_s": steps / elapsed, "episodes": episodes, "core": None}
        u = env.unwrapped
        if hasattr(u, "robot") and hasattr(u, "sim"):
            row.update(bench_core(u, steps, seed))
        return row
    finally:
        env.close()


def bench_core(u, steps: int, seed: int) -> dict:
    """IK + motor command + physics substeps alone, from the same kind of random actions."""
    import pybullet as pb

    rng = np.random.default_rng(seed)
    u.reset(seed=seed)
    cid, n_sub = u.sim.cid, u.sim.substeps
    t_ik = t_phys = 0.0
    for i in range(steps):
        if i % u.max_episode_steps == 0:
            u.reset(seed=int(rng.integers(2**31 - 1)))
        a = rng.uniform(-1.0, 1.0, 4)
        t0 = time.perf_counter()
        u.robot.set_action(a)
        t1 = time.perf_counter()
        for _ in range(n_sub):
            pb.stepSimulation(physicsClientId=cid)
        t2 = time.perf_counter()
        t_ik += t1 - t0
        t_phys += t2 - t1
    return {
        "core": steps / (t_ik + t_phys),
        "ik_us": 1e6 * t_ik / steps,
        "phys_us": 1e6 * t_phys / steps,
        "substeps": n_sub,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=2000, help="env steps per domain")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from serlfd_cli.envs import ENV_IDS

    rows, skipped = [], []
    for env_id in ENV_IDS:
        try:
            rows.append(bench_env(env_id, args.steps, args.seed))
        except (
            ImportError,
            ModuleNotFoundError,
            AttributeError,
        ) as exc:  # a domain not written yet
            skipped.append((env_id, f"{type(exc).__name__}: {exc}"))

    head = f"{'env id':<32} {'steps/s':>9} {'episodes':>9} {'substeps':>9} {'IK us':>8} {'physics us':>11} {'core steps/s':>13} {'core share':>11}"
    print(head)
    print("-" * len(head))
    for r in rows:
        if r["core"] is None:
            print(f"{r['id']:<32} {r['steps_per_s']:>9.0f} {r['episodes']:>9d}")
            continue
        share = r["steps_per_s"] / r["core"]  # core time / env step time
        print(
            f"{r['id']:<32} {r['steps_per_s']:>9.0f} {r['episodes']:>9d} {r['substeps']:>9d} "
            f"{r['ik_us']:>8.0f} {r['phys_us']:>11.0f} {r['core']:>13.0f} {share:>10.0%}"
        )
    for env_id, why in skipped:
        print(f"{env_id:<32} skipped ({why})")
    print(
        "\ncore = IK + motor command + physics substeps of one step; core share = the part of an env "
        "step's time they take (the rest: observation, predicates, reward, wrappers)."
    )


if __name__ == "__main__":
    main()
