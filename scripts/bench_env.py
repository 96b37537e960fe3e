"""Headless env steps per second with random actions, for every registered domain.

    python scripts/bench_env.py [--steps 2000] [--rounds 3] [--seed 0]

Each domain runs ``--rounds`` rounds of ``--steps`` random-action steps (resetting when an episode
ends) through ``make_env``, as training uses it; the table shows the best round (the machine is
shared, so the best round is the least disturbed one). For the robot domains the IK + motor command
(``PandaRobot.set_action``) and the physics substeps (``RobotEnv._run_physics``) are timed inside
those same steps, and their share of a step is printed: the rest is observation, predicates, reward
and the wrappers.
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np


class _Timer:
    def __init__(self) -> None:
        self.seconds = 0.0

    def wrap(self, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def bench_env(env_id: str, steps: int, rounds: int, seed: int) -> dict:
    from serlfd_cli.envs import make_env

    env = make_env(env_id)
    try:
        u = env.unwrapped
        robot = hasattr(u, "robot") and hasattr(u, "_run_physics")
        ik, phys = _Timer(), _Timer()
        if robot:
            u.robot.set_action = ik.wrap(u.robot.set_action)
            u._run_physics = phys.wrap(u._run_physics)
        rng = np.random.default_rng(seed)
        env.action_space.seed(seed)
        best = None
        for _ in range(rounds):
            ik.seconds = phys.seconds = 0.0
            env.reset(seed=int(rng.integers(2**31 - 1)))
            episodes = 1
            t0 = time.perf_counter()
            for _ in range(steps):
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                if terminated or truncated:
                    env.reset(seed=int(rng.integers(2**31 - 1)))
                    episodes += 1
            elapsed = time.perf_counter() - t0
            row = {
                "id": env_id,
                "steps_per_s": steps / elapsed,
                "episodes": episodes,
                "robot": robot,
                "ik_us": 1e6 * ik.seconds / steps,
                "phys_us": 1e6 * phys.seconds / steps,
                "step_us": 1e6 * elapsed / steps,
                "substeps": getattr(getattr(u, "sim", None), "substeps", 0),
            }
            if best is None or row["steps_per_s"] > best["steps_per_s"]:
                best = row
        return best
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=2000, help="env steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds per domain (best is shown)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from serlfd_cli.envs import DOMAINS

    rows, skipped = [], []
    for env_id in (spec.env_id for spec in DOMAINS.values()):
        try:
            rows.append(bench_env(env_id, args.steps, args.rounds, args.seed))
        except (ImportError, AttributeError) as exc:  # a domain whose module is not written yet
            skipped.append((env_id, f"{type(exc).__name__}: {exc}"))

    head = (
        f"{'env id':<30} {'steps/s':>8} {'us/step':>8} {'substeps':>8} {'IK us':>7} "
        f"{'physics us':>10} {'IK+phys share':>13}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        if not r["robot"]:
            print(f"{r['id']:<30} {r['steps_per_s']:>8.0f} {r['step_us']:>8.0f}")
            continue
        share = (r["ik_us"] + r["phys_us"]) / r["step_us"]
        print(
            f"{r['id']:<30} {r['steps_per_s']:>8.0f} {r['step_us']:>8.0f} {r['substeps']:>8d} "
            f"{r['ik_us']:>7.0f} {r['phys_us']:>10.0f} {share:>12.0%}"
        )
    for env_id, why in skipped:
        print(f"{env_id:<30} skipped ({why})")
    print(
        f"\n{args.rounds} rounds x {args.steps} random-action steps per domain, best round shown; "
        "IK+phys share = (IK + motor command + physics substeps) / whole env step."
    )


if __name__ == "__main__":
    main()
