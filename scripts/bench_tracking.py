"""Tracking overhead of a realistic run: 3000 episodes x 15 metrics, flushed every 10 episodes.

Times the same fake training loop (metrics made up per episode, no RL) without tracking and
through MlflowTracker into a fresh SQLite store (or --uri), and a Rerun recording of one
robot episode. Prints seconds; the percentage is of an estimated real run (SPEC section 10:
about 121 env steps/s for TD3 at 1 update/step, 50 steps per robot episode).

    .venv/bin/python scripts/bench_tracking.py [--episodes 3000] [--metrics 15] [--log-every 10]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np


class FrozenRecipe:
    """Stands for a Recipe: what MlflowTracker.start reads (so the bench need not import torch)."""

    domain, agent = "robot-push-simple", "td3"

    def flat_params(self) -> dict:
        params = {f"section{i // 10}.param{i}": float(i) for i in range(60)}
        params["td3.hidden"] = [400, 300]
        return params

    def model_dump(self, mode: str = "json") -> dict:
        return {"domain": self.domain, "agent": self.agent, "train": {"episodes": 3000}}


def metrics_of(episode: int, n: int) -> dict[str, float]:
    base = {"score": math.sin(episode), "score_100": 0.1 * episode, "success": float(episode % 2)}
    for i in range(n - len(base)):
        base[f"m{i}"] = episode * 0.001 + i
    return base


def loop(episodes: int, n: int, log_every: int, tracker=None) -> float:
    t0 = time.perf_counter()
    for episode in range(1, episodes + 1):
        metrics = metrics_of(episode, n)
        if tracker is not None:
            tracker.log_episode(episode, metrics)
            if episode % log_every == 0:
                tracker.flush()
    if tracker is not None:
        tracker.flush()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3000)
    ap.add_argument("--metrics", type=int, default=15)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument(
        "--uri", default=None, help="tracking URI (default: a fresh SQLite file in a temp folder)"
    )
    ap.add_argument(
        "--steps-per-second",
        type=float,
        default=121.0,
        help="real training speed for the percentage",
    )
    ap.add_argument("--episode-steps", type=int, default=50)
    args = ap.parse_args()

    t = time.perf_counter()
    from serlfd_cli.tracking.mlflow import MlflowTracker

    import_s = time.perf_counter() - t
    bare = loop(args.episodes, args.metrics, args.log_every)

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        tracker = MlflowTracker(Path(tmp), tracking_uri=args.uri)
        open_s = time.perf_counter() - t
        t = time.perf_counter()
        tracker.start(FrozenRecipe(), "se", 1, "bench")
        start_s = time.perf_counter() - t
        tracked = loop(args.episodes, args.metrics, args.log_every, tracker)
        t = time.perf_counter()
        tracker.set_terminated("FINISHED")
        end_s = time.perf_counter() - t
        history = tracker.client.get_metric_history(
            tracker.client.search_runs([tracker.experiment_id("robot-push-simple", "td3")])[
                0
            ].info.run_id,
            "score",
        )
        assert len(history) == args.episodes, len(history)

        from serlfd_cli.tracking.rerun import RerunRecorder

        rng = np.random.default_rng(0)
        frames = rng.integers(0, 255, (args.episode_steps, 128, 128, 3), dtype=np.uint8)
        t = time.perf_counter()
        with RerunRecorder(Path(tmp) / "bench.rrd", "serlfd-bench", ("a", "b", "c", "d")) as rec:
            for step in range(args.episode_steps):
                rec.log_step(1, step, frames[step], np.ones(4), rng.normal(size=4), -1.0, -0.2)
        rerun_s = time.perf_counter() - t

    overhead = tracked - bare
    per_run = overhead + start_s + end_s
    real_run = args.episodes * args.episode_steps / args.steps_per_second
    n_metrics = args.episodes * args.metrics
    print(f"store: {tracker.tracking_uri if args.uri else 'fresh SQLite file'}")
    print(
        f"{args.episodes} episodes x {args.metrics} metrics = {n_metrics} values, flush every {args.log_every} episodes"
    )
    print(f"loop without tracking:  {bare:8.3f} s")
    print(
        f"loop with tracking:     {tracked:8.3f} s  (overhead {overhead:.3f} s, {1e6 * overhead / n_metrics:.1f} us per value)"
    )
    print(f"start run (params, recipe.yaml): {start_s:.3f} s; set_terminated: {end_s:.3f} s")
    print(
        f"one-time: import mlflow {import_s:.2f} s, open store {open_s:.2f} s (creates the schema when new)"
    )
    print(
        f"tracking per run: {per_run:.3f} s = {100 * per_run / real_run:.3f}% of a real run "
        f"(~{real_run:.0f} s at {args.steps_per_second:g} steps/s x {args.episode_steps} steps)"
    )
    print(
        f"rerun: one {args.episode_steps}-step episode with 128x128 frames: {rerun_s:.3f} s "
        f"({1e3 * rerun_s / args.episode_steps:.2f} ms per step)"
    )


if __name__ == "__main__":
    main()
