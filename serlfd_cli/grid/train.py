"""One seed of Algorithm 1 run to its end: checkpointed, and watched by its observers.

``Trainer`` (``serlfd_cli.algorithm``) is the algorithm. ``train`` starts it (or resumes it from its
checkpoint, ``serlfd_cli.grid.checkpoints``), runs it episode by episode, checkpoints it every
``tracking.checkpoint_every`` episodes, and shows every new episode to the run's observers
(``serlfd_cli.tracking.observers``: the MLflow run, the Rerun recording, the explanation
artifacts). A NaN loss stops it naming the loss; the run always ends with a status.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from serlfd_cli.algorithm import NonFinite, Trainer
from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid import signals as grid_signals
from serlfd_cli.grid.checkpoints import (
    RUN_INFO,
    check_finite,
    check_writable,
    drop_fallback,
    load_checkpoint,
    save_checkpoint,
    stopped_error,
)
from serlfd_cli.recipes import Recipe
from serlfd_cli.system import numerics
from serlfd_cli.system.files import write_atomic
from serlfd_cli.variants import Variant


def train(
    recipe: Recipe,
    variant: Variant,
    seed: int,
    run_dir: Path,
    *,
    profile: str = "custom",
    device: str = "cpu",
    tracker=None,
    parent_run_id: str | None = None,
    resume: bool = False,
    demos: str | Path | None = None,
    progress=None,
    label: str | None = None,
) -> dict[str, float]:
    """Algorithm 1 for one seed, tracked. Returns the summary of the run.

    ``tracker``: an ``MlflowTracker`` (or None: nothing is logged). ``label``: the group the run
    is compared in (default: the variant's name; e.g. ``se-frozen`` for a configuration of it).
    ``demos``: a folder of demonstrations (default ``demos/<domain>``). ``resume``: continue from the
    run folder's checkpoint; episodes already in the tracker are rerun but not logged again, so
    the history has neither gaps nor duplicates and equals an uninterrupted run.
    ``progress(episode, metrics)`` is called after every episode.
    """
    from serlfd_cli.tracking.observers import run_observers

    run_dir = Path(run_dir)
    check_writable(run_dir)
    if resume:
        trainer, logged_upto = _resume(recipe, variant, seed, run_dir, device, tracker)
    else:
        trainer, logged_upto = _start(
            recipe, variant, seed, run_dir, device, tracker, profile, parent_run_id, demos, label
        )
    observers = run_observers(trainer, tracker, run_dir)
    watch = RunFolderWatch(run_dir, recipe, observers, logged_upto, progress)

    t0 = time.perf_counter()
    metrics: dict[str, float] = {}
    status = "FAILED"
    try:
        try:
            metrics = trainer.run(recipe.train.episodes, [watch])
        except NonFinite as bad:  # the algorithm stops; the message says what was kept
            raise stopped_error(bad.key, bad.value, bad.when, run_dir) from None
        _checkpoint(trainer, run_dir, observers)
        for observer in observers:
            observer.finished(trainer)
        drop_fallback(run_dir)
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    except BaseException:
        if grid_signals.worker.stopping:  # the grid's stop, surfacing as another library's error
            status = "KILLED"
        raise
    finally:
        for observer in reversed(observers):
            observer.close(status)
    return {
        "episodes": trainer.episode,
        "score_100": metrics.get(
            "score_100", float(np.mean(trainer.scores)) if trainer.scores else float("nan")
        ),
        "success_rate_100": metrics.get("success_rate_100", float("nan")),
        "env_steps": trainer.env_steps,
        "wall_seconds": time.perf_counter() - t0,
        "run_dir": str(run_dir),
    }


class RunFolderWatch:
    """What each episode of ``Trainer.run`` means to a run folder, in this order: a NaN metric
    stops it, a diverging SE-Net is reported, the tracking observers see the episodes its store
    lacks (after ``logged_upto``: a resumed run logs none twice), every ``checkpoint_every``-th
    is checkpointed, and ``progress(episode, metrics)`` hears of it."""

    def __init__(self, run_dir: Path, recipe: Recipe, observers, logged_upto: int, progress):
        self.run_dir, self.tracking = run_dir, recipe.tracking
        self.observers, self.logged_upto, self.progress = observers, logged_upto, progress

    def wants_recording(self, episode: int) -> bool:
        every = self.tracking.rerun_every
        return bool(every and episode > self.logged_upto and episode % every == 0)

    def episode(self, trainer: Trainer, episode: int, metrics, ep, record: bool) -> None:
        check_finite(metrics, episode, self.run_dir)
        alarm = trainer.explosion_watch.check(episode, metrics)
        if alarm is not None:
            print(f"{self.run_dir.name}: {alarm}", file=sys.stderr, flush=True)
        if episode > self.logged_upto:
            for observer in self.observers:
                observer.episode(trainer, episode, metrics, ep, record)
        every = self.tracking.checkpoint_every
        if every and episode % every == 0:
            _checkpoint(trainer, self.run_dir, self.observers)
        if self.progress is not None:
            self.progress(episode, metrics)


def machine_tag() -> str:
    """The machine and numerics this process trains with (``numerics.record``), as a tag."""
    return json.dumps(numerics.record(), sort_keys=True)


def _checkpoint(trainer: Trainer, run_dir: Path, observers) -> None:
    for observer in observers:
        observer.before_checkpoint()  # the metrics first: a resumed run never has a gap
    save_checkpoint(trainer, run_dir)


def _resume(recipe, variant, seed, run_dir, device, tracker) -> tuple[Trainer, int]:
    """The trainer as its checkpoint left it, and the last episode its tracked run holds."""
    info = json.loads((run_dir / RUN_INFO).read_text())
    trainer = Trainer(recipe, variant, seed, device=device, demos=info.get("demos"))
    state, path = load_checkpoint(run_dir)
    try:
        trainer.load_state_dict(state)
    except (KeyError, ValueError) as exc:
        raise SerlfdError(f"cannot resume from it: {exc}", path=path) from None
    if tracker is None:
        return trainer, 0
    from serlfd_cli.tracking import MACHINE_RESUMED_TAG

    logged = tracker.resume(info["run_id"], spool_dir=run_dir)
    tracker.set_tags({MACHINE_RESUMED_TAG: machine_tag()})
    return trainer, logged


def _start(
    recipe, variant, seed, run_dir, device, tracker, profile, parent_run_id, demos, label
) -> tuple[Trainer, int]:
    """A new run: its tracked run and ``run.json``, steps 2 and 3 of Algorithm 1, a checkpoint."""
    from serlfd_cli.tracking import MACHINE_TAG, RECIPE_DIGEST_TAG, RUN_DIR_TAG

    trainer = Trainer(recipe, variant, seed, device=device, demos=demos)
    run_id = None
    if tracker is not None:
        run_id = tracker.start(
            recipe,
            variant.name,
            seed,
            profile,
            parent_run_id=parent_run_id,
            label=label,
            spool_dir=run_dir,
        )
        tracker.set_tags(
            {
                RUN_DIR_TAG: str(run_dir.resolve()),
                RECIPE_DIGEST_TAG: recipe.digest(),
                MACHINE_TAG: machine_tag(),
            }
        )
    info = {
        "run_id": run_id,
        "variant": variant.name,
        "label": label or variant.name,
        "seed": seed,
        "profile": profile,
        "demos": None if demos is None else str(Path(demos).resolve()),
        "recipe": recipe.model_dump(mode="json"),
    }
    write_atomic(run_dir / RUN_INFO, json.dumps(info, indent=2))
    try:
        try:
            trainer.setup()
        except NonFinite as bad:
            raise stopped_error(bad.key, bad.value, bad.when, run_dir) from None
        save_checkpoint(trainer, run_dir)
    except BaseException as exc:  # a run that fails before its first episode still ends
        if tracker is not None and tracker.run_id is not None:
            tracker.set_terminated("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED")
        raise
    return trainer, 0
