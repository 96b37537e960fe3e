"""Section 5, tracking: ``train()`` with MLflow and Rerun on against the same run with both off.

The two runs (TD3fD+SE, which also writes the explanation artifacts) are threads of this process
that hand a baton to each other every chunk, never running at once; a chunk is ``every`` episodes,
so each holds one recording. The per-episode times split the cost into MLflow per episode and one
recording, which projects the overhead at the recipe's own ``rerun_every``.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from .arms import Arm, interleave, ratio_numbers, time_ratio
from .checks import TRACKING_TARGET, Check
from .settings import SEED, Settings, configure_torch, load, recipe_rerun_every


class TrainThreadArm(Arm):
    """``train()`` in a thread; it runs only while it holds the baton (one chunk of episodes).

    The first episode (with setup, pretraining and the random steps) runs in ``prepare``; each
    chunk is then ``chunk_episodes`` episodes; the last chunk also holds the end of ``train()``
    (final flush, checkpoint and, when tracked, the weights artifact).
    """

    def __init__(
        self,
        name: str,
        recipe,
        variant: str,
        tracked: bool,
        tmp: Path,
        s: Settings,
        chunk_episodes: int,
    ):
        super().__init__()
        self.name, self.recipe, self.variant, self.tracked, self.tmp, self.s = (
            name,
            recipe,
            variant,
            tracked,
            tmp,
            s,
        )
        self.chunk_episodes = chunk_episodes
        self._go, self._done = threading.Event(), threading.Event()
        self._error: BaseException | None = None
        self._left = 0
        self._t0 = 0.0
        self._seconds = 0.0
        self._cpu = 0.0
        self._c0 = 0.0
        self._env_steps = 0
        self._steps_at_go = 0
        self._last = 0.0
        self.episode_seconds: list[tuple[int, float]] = []  # (episode, wall seconds incl. tracking)
        self.finished = False

    def _prepare(self) -> None:
        from serlfd_cli.variants import get_variant

        self.tracker = None
        if self.tracked:
            from serlfd_cli.tracking.mlflow import MlflowTracker

            self.tracker = MlflowTracker(
                self.tmp / "results", tracking_uri=f"sqlite:///{self.tmp / 'mlflow.db'}"
            )
        self._variant = get_variant(self.variant)
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        self._wait()

    def _wait(self) -> None:
        self._done.wait()
        self._done.clear()
        if self._error is not None:
            raise RuntimeError(f"{self.name} failed") from self._error

    def _hand_back(self) -> None:
        self._seconds = time.perf_counter() - self._t0
        self._cpu = time.process_time() - self._c0
        self._done.set()
        self._go.wait()
        self._go.clear()
        self._t0, self._c0 = time.perf_counter(), time.process_time()
        self._last = self._t0

    def _progress(self, episode: int, metrics: dict[str, float]) -> None:
        self._env_steps = int(metrics["env_steps"])
        now = time.perf_counter()
        if episode > 1:
            self.episode_seconds.append((episode, now - self._last))
        self._last = now
        if episode == 1:  # end of prepare
            self._hand_back()
            return
        self._left -= 1
        if self._left == 0 and episode < self.recipe.train.episodes:
            self._hand_back()

    def _run(self) -> None:
        from serlfd_cli.grid.train import train

        try:
            configure_torch()
            train(
                self.recipe,
                self._variant,
                SEED,
                self.tmp / self.name,
                profile="bench",
                tracker=self.tracker,
                demos=self.s.demos,
                progress=self._progress,
            )
            self._seconds = time.perf_counter() - self._t0
            self._cpu = time.process_time() - self._c0
        except BaseException as exc:  # noqa: BLE001 - reported in the main thread
            self._error = exc
        self.finished = True
        self._done.set()

    def _chunk(self, n: int) -> tuple[int, float]:
        if self.finished:
            return 0, 0.0
        self._left = self.chunk_episodes
        steps0 = self._env_steps
        self._go.set()
        self._wait()
        self._chunk_cpu = self._cpu
        return self._env_steps - steps0, self._seconds

    def close(self) -> None:
        if not self.finished:  # should not happen: the episodes are sized to the chunks
            self._left = 10**9
            self._go.set()
            self._thread.join(timeout=600)


def run_tracking(s: Settings, tmp: Path, log, every: int, verdict: bool) -> Check:
    """Tracking on (MLflow, Rerun every ``every`` episodes) against off; ``verdict``: the check
    with the target (at the recipe's own ``rerun_every``), else an informative line."""
    # every chunk is `every` episodes, so each round holds exactly one recording
    chunk_eps = every
    rounds = max(2, (s.reps + 1) // 3) if not verdict or s.tiny else 2
    episodes = 1 + chunk_eps * rounds
    s = Settings(**{**s.__dict__, "reps": rounds, "rerun_every": every})
    extra = [f"train.episodes={episodes}"]
    off = TrainThreadArm(
        f"tracking_off_{every}",
        load("td3", s, [*extra, "tracking.rerun_every=0"]),
        "se",
        False,
        tmp / f"off_{every}",
        s,
        chunk_eps,
    )
    on = TrainThreadArm(
        f"tracking_on_{every}",
        load("td3", s, [*extra, f"tracking.rerun_every={every}"]),
        "se",
        True,
        tmp / f"on_{every}",
        s,
        chunk_eps,
    )
    interleave([off, on], s, log)
    if off.steps != on.steps:
        log(
            f"  note: the runs took different step counts ({off.steps} vs {on.steps}); comparing time per step"
        )
    ratio = time_ratio(on, off)
    # per-episode times (episode + its tracking): split the cost into every-episode MLflow logging (m)
    # and one recording (c), to project the overhead at the recipe's own rerun_every
    recipe_every = recipe_rerun_every()
    t_off = (
        float(np.mean([t for _, t in off.episode_seconds])) if off.episode_seconds else float("nan")
    )
    rec = [t for e, t in on.episode_seconds if e % s.rerun_every == 0]
    plain = [t for e, t in on.episode_seconds if e % s.rerun_every != 0]
    m = max(0.0, float(np.mean(plain)) - t_off) if plain else 0.0  # below the noise: clamp at 0
    c = max(0.0, float(np.mean(rec)) - (t_off + m)) if rec else float("nan")
    projected = (m + c / recipe_every) / t_off if recipe_every else m / t_off
    return Check(
        "tracking" if verdict else f"tracking_every{every}",
        f"5 tracking on vs off, Rerun every {every} (time/step)",
        ratio,
        TRACKING_TARGET if verdict else math.inf,
        "max",
        f"MLflow + Rerun every {s.rerun_every} episodes: +{100 * (ratio - 1):.1f}%; one recording "
        f"~{c:.2f} s, MLflow ~{1e3 * m:.0f} ms/episode (episode {t_off:.2f} s) -> at the recipe's "
        f"rerun_every={recipe_every}: ~+{100 * projected:.1f}%",
        {
            "on": on.summary(),
            "off": off.summary(),
            "rerun_every": every,
            "variant": "se",
            "episodes_timed": episodes - 1,
            "seconds_per_recording": c,
            "mlflow_seconds_per_episode": m,
            "episode_seconds_off": t_off,
            "recipe_rerun_every": recipe_every,
            "projected_overhead_at_recipe_rerun_every": projected,
            **ratio_numbers(on, off),
            "note": "initial_random_steps as in the recipe unless --tiny; one untimed first episode per run; "
            "CPU time is the whole process's (Rerun and MLflow work in their own threads)",
        },
        cpu_ratio=time_ratio(on, off, cpu=True),
        compares=f"time per env step of train() (TD3fD+SE) with MLflow (SQLite) and Rerun "
        f"recording every {every} episodes over the same run with both off"
        + (" (the recipe's rerun_every: the verdict)" if verdict else " (shown, no target)"),
    )
