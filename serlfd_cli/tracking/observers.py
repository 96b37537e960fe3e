"""What watches a training run: the MLflow run, the Rerun recording and the explanation artifacts.

Each is an observer of ``serlfd_cli.grid.train``'s loop (``Observer``): it is shown every episode
that was not logged before (with its metrics and, every ``tracking.rerun_every``-th, its recorded
frames), is told before each checkpoint and at the end, and is closed with the run's status. It
only reads the trainer; what the algorithm computes does not depend on which observers watch.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
import torch

from serlfd_cli.system.files import atomic_file
from serlfd_cli.tracking import RERUN_PATH_TAG

# The metrics the Rerun recording gets every episode: outcomes and the SE-Net's diagnostics.
DIAGNOSTIC_PREFIXES = ("se_heldout", "se_delta_h", "se_logit_r", "se_explanation", "se_u_abs")
DIAGNOSTIC_PREFIXES += ("shaping",)
OUTCOMES = {"score_100", "success_rate_100", "one_object_rate_100"}


def diagnostic_metrics(metrics: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in metrics.items() if k in OUTCOMES or k.startswith(DIAGNOSTIC_PREFIXES)}


def explained_utilities(trainer, ep) -> np.ndarray | None:
    """Per state, one utility per predicate as the figures show it (``SelfExplainer.per_predicate``)."""
    if trainer.explainer is None:
        return None
    raw = torch.as_tensor(np.stack(ep.utilities))
    return trainer.explainer.per_predicate(raw).numpy()


class Observer:
    """Does nothing; an observer overrides what it watches."""

    def episode(self, trainer, episode: int, metrics: dict[str, float], ep, record: bool) -> None:
        """A finished episode (``record``: its frames, predicates and utilities were kept)."""

    def before_checkpoint(self) -> None:
        """A checkpoint is about to be written: whatever it says must be stored first."""

    def finished(self, trainer) -> None:
        """Every episode ran and the last checkpoint is written."""

    def close(self, status: str) -> None:
        """The run ends: ``FINISHED``, ``FAILED`` or ``KILLED``."""


class MlflowObserver(Observer):
    """The seed's MLflow run: its metrics (flushed every ``log_every`` episodes and before every
    checkpoint, so a resumed run has no gap), its final weights, its status."""

    def __init__(self, tracker, log_every: int, run_dir: Path):
        self.tracker, self.log_every, self.run_dir = tracker, log_every, Path(run_dir)

    def episode(self, trainer, episode, metrics, ep, record) -> None:
        self.tracker.log_episode(episode, metrics)
        if episode % self.log_every == 0:
            self.tracker.flush()

    def before_checkpoint(self) -> None:
        self.tracker.flush()

    def finished(self, trainer) -> None:
        weights = self.run_dir / "weights.pt"
        explainer = None if trainer.explainer is None else trainer.explainer.state_dict()
        with atomic_file(weights) as fh:  # never through a link planted at weights.pt
            torch.save({"agent": trainer.agent.state_dict(), "explainer": explainer}, fh)
        self.tracker.log_artifact(weights, "checkpoints")

    def close(self, status: str) -> None:
        if self.tracker.run_id is not None:
            self.tracker.set_terminated(status)


def new_segment(run_dir: Path, episode: int) -> Path:
    """A recording file no other segment has: ``recording.from<episode>.rrd``, else (a second
    resume from the same checkpoint) ``recording.from<episode>.2.rrd``, ``.3``...; its name is
    taken with an exclusive create, so a segment is never written over."""
    base = f"recording.from{episode:06d}"
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    for n in itertools.count(1):
        path = Path(run_dir) / (f"{base}.rrd" if n == 1 else f"{base}.{n}.rrd")
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return path
    raise AssertionError("unreachable")  # pragma: no cover


def log_steps(recorder, trainer, ep, episode: int, shaped=None) -> None:
    """Every step of a recorded episode to a Rerun recording: the frame, p, the SE-Net's u
    (normalised over the trajectory), the reward and, where given, the shaped reward."""
    p_states = np.concatenate([np.asarray(ep.p), np.asarray(ep.p2[-1:])])
    rewards = np.concatenate([[0.0], np.asarray(ep.r, dtype=np.float64)])
    shaped_at = None if shaped is None else np.concatenate([[0.0], shaped])
    utilities = explained_utilities(trainer, ep)
    for t, frame in enumerate(ep.frames):
        recorder.log_step(
            episode,
            t,
            frame,
            p_states[t],
            None if utilities is None else utilities[t],
            float(rewards[t]),
            None if shaped_at is None else float(shaped_at[t]),
        )


class RerunObserver(Observer):
    """The run's Rerun recording: the diagnostics every episode, every step of a recorded one.
    A resumed run writes a new segment, ``recording.from<episode>.rrd`` (``.2.rrd``, ``.3.rrd``
    when an earlier resume from the same episode wrote one: see :func:`new_segment`)."""

    def __init__(self, trainer, run_dir: Path, tracker=None):
        from serlfd_cli.tracking.rerun import RerunRecorder

        segment = new_segment(Path(run_dir), trainer.episode)
        self.recorder = RerunRecorder(
            segment,
            f"serlfd-{trainer.recipe.domain}",
            trainer.predicate_names,
            recording_id=tracker.run_id if tracker is not None else None,
        )
        if tracker is not None:
            tracker.set_tags({RERUN_PATH_TAG: str(segment.resolve())})

    def episode(self, trainer, episode, metrics, ep, record) -> None:
        self.recorder.log_diagnostics(episode, diagnostic_metrics(metrics))
        if record:
            log_steps(self.recorder, trainer, ep, episode, trainer.shaped_rewards(ep))

    def before_checkpoint(self) -> None:
        self.recorder.flush()  # the diagnostics up to the checkpoint are in the file

    def close(self, status: str) -> None:
        self.recorder.close()


class ExplanationObserver(Observer):
    """The explanation record of every recorded episode, and at the end of one greedy episode in
    the colour layout the demonstrations never show, as MLflow artifacts (``explain/``)."""

    def __init__(self, tracker, run_dir: Path):
        self.tracker, self.run_dir = tracker, Path(run_dir)

    def episode(self, trainer, episode, metrics, ep, record) -> None:
        if record and trainer.explainer is not None:
            self.log(trainer, ep, episode)

    def finished(self, trainer) -> None:
        swapped = trainer.swapped_layout_episode()
        if swapped is not None:
            self.log(trainer, swapped, trainer.episode, swapped=True)

    def log(self, trainer, ep, episode: int, swapped: bool = False) -> None:
        from serlfd_cli.tracking.explanations import artifact_path, save_explanation

        name = artifact_path(episode, swapped=swapped)
        layout = getattr(trainer.env.unwrapped, "colour_layout", None)
        path = self.run_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        save_explanation(
            path,
            np.stack(ep.frames),
            np.concatenate([np.asarray(ep.p), np.asarray(ep.p2[-1:])]),
            explained_utilities(trainer, ep),
            trainer.predicate_names,
            rewards=np.concatenate([[0.0], np.asarray(ep.r, dtype=np.float64)]),
            domain=trainer.recipe.domain,
            agent=trainer.recipe.agent,
            variant=trainer.variant.name,
            seed=trainer.seed,
            episode=episode,
            **({"layout": str(layout)} if layout else {}),
        )
        self.tracker.log_artifact(path, str(Path(name).parent))


def run_observers(trainer, tracker, run_dir: Path) -> list[Observer]:
    """The observers of a run: MLflow and the explanations when tracked, Rerun when recording."""
    observers: list[Observer] = []
    if tracker is not None:
        observers.append(MlflowObserver(tracker, trainer.recipe.tracking.log_every, run_dir))
    if trainer.recipe.tracking.rerun_every:
        observers.append(RerunObserver(trainer, run_dir, tracker))
    if tracker is not None:
        observers.append(ExplanationObserver(tracker, run_dir))
    return observers
