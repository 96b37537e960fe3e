"""A run folder's files for resuming: the checkpoint (and the one before it) and ``run.json``.

``save_checkpoint`` writes atomically and keeps the previous checkpoint; ``load_checkpoint`` falls
back to it when the newest is unreadable, and refuses (naming every file) when neither is usable,
so a run never silently restarts from scratch.
"""

from __future__ import annotations

import os
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid_signals import interrupts_held

CHECKPOINT, PREVIOUS_CHECKPOINT, RUN_INFO = "checkpoint.pt", "checkpoint.prev.pt", "run.json"


def save_checkpoint(trainer, run_dir: Path) -> Path:
    """Write the trainer's state atomically; the previous checkpoint is kept as a fallback. An
    interrupt that comes during the write is handled once the new file is complete."""
    path, previous, tmp = (
        run_dir / CHECKPOINT,
        run_dir / PREVIOUS_CHECKPOINT,
        run_dir / (CHECKPOINT + ".tmp"),
    )
    with interrupts_held():
        with tmp.open("wb") as fh:
            torch.save(trainer.state_dict(), fh)
            fh.flush()
            os.fsync(fh.fileno())
        if path.exists():
            os.replace(path, previous)
        os.replace(tmp, path)
    return path


def load_checkpoint(run_dir: Path) -> tuple[dict[str, Any], Path]:
    """The newest readable checkpoint of a run folder; a corrupt one falls back to the previous.

    Raises SerlfdError naming every file tried when none is usable: a run never silently
    restarts from scratch.
    """
    problems = []
    for name in (CHECKPOINT, PREVIOUS_CHECKPOINT):
        path = run_dir / name
        if not path.exists():
            problems.append(f"{name}: missing")
            continue
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
            if not isinstance(state, dict) or "episode" not in state:
                raise ValueError("not a serlfd checkpoint")
            if problems:
                warnings.warn(
                    f"{run_dir / CHECKPOINT} unusable ({problems[-1]}); resuming from {path}",
                    stacklevel=2,
                )
            return state, path
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, not raised
            problems.append(
                f"{name}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            )
    raise SerlfdError(f"no usable checkpoint to resume from ({'; '.join(problems)})", path=run_dir)


def check_finite(
    metrics: dict[str, float], episode: int, run_dir: Path, when: str | None = None
) -> None:
    """A NaN or inf loss stops the run, naming the loss and the episode (or ``when``)."""
    for key, value in metrics.items():
        if not np.isfinite(value):
            kept = (
                f"last good checkpoint kept in {run_dir}"
                if (Path(run_dir) / CHECKPOINT).exists()
                else f"no checkpoint was written yet in {run_dir}"
            )
            raise SerlfdError(
                f"{key} became {value} at {when or f'episode {episode}'}; stopped, {kept}",
                field=key,
            )


def check_writable(folder: Path) -> None:
    """Fail before training when the results folder cannot be written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = (
            folder / f".write-probe-{os.getpid()}-{threading.get_ident()}"
        )  # grids probe at once
        probe.write_bytes(b"0" * 4096)
        probe.unlink()
    except OSError as exc:
        raise SerlfdError(
            f"cannot write the results folder ({exc.strerror or exc})", path=folder
        ) from None
