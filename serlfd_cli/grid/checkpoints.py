"""A run folder's files for resuming: the checkpoint (and the one before it) and ``run.json``.

``save_checkpoint`` writes atomically and keeps the previous checkpoint; ``load_checkpoint`` falls
back to it when the newest is unreadable, and refuses (naming every file) when neither is usable,
so a run never silently restarts from scratch.

A checkpoint holds only tensors and plain data (numbers, strings, lists, dicts; numpy values are
stored as tensors and Python numbers), and is loaded with ``torch.load(..., weights_only=True)``:
unpickling it runs no code. A run folder can be written by others (a shared disk, a cluster's
results folder, a colleague's run); a file that names anything else to build (a crafted pickle)
is refused with one line, and nothing of it runs. It is not tried as a fallback either.
"""

from __future__ import annotations

import errno
import os
import pickle
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid.signals import interrupts_held
from serlfd_cli.system.files import DiskFull, probe_writable, refuse_link

CHECKPOINT, PREVIOUS_CHECKPOINT, RUN_INFO = "checkpoint.pt", "checkpoint.prev.pt", "run.json"


def save_checkpoint(trainer, run_dir: Path) -> Path:
    """Write the trainer's state atomically; the previous checkpoint is kept as a fallback. An
    interrupt that comes during the write is handled once the new file is complete."""
    path, previous = refuse_link(run_dir / CHECKPOINT), refuse_link(run_dir / PREVIOUS_CHECKPOINT)
    with interrupts_held():
        # a private temporary name (a link planted at a fixed one would be written through)
        fd, tmp = tempfile.mkstemp(dir=run_dir, prefix=f".{CHECKPOINT}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                torch.save(plain_state(trainer.state_dict()), fh)
                fh.flush()
                os.fsync(fh.fileno())
        except (OSError, RuntimeError) as exc:  # torch's zip writer says ENOSPC as a RuntimeError
            written = Path(tmp).stat().st_size if Path(tmp).exists() else 0
            Path(tmp).unlink(missing_ok=True)
            needed = max(written, path.stat().st_size if path.exists() else 0)
            full = getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT)
            if full or shutil.disk_usage(run_dir).free < needed:
                raise DiskFull(path, needed) from None
            raise
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        if path.exists():
            os.replace(path, previous)
        os.replace(tmp, path)
    return path


def drop_fallback(run_dir: Path) -> bool:
    """A finished run's previous checkpoint, removed once its last one reads back whole (the
    fallback is for a kill mid-write, which a finished run is past); True when removed."""
    path, previous = run_dir / CHECKPOINT, refuse_link(run_dir / PREVIOUS_CHECKPOINT)
    if not previous.exists():
        return False
    try:  # memory-mapped: every tensor's bytes are checked to be there without reading them in
        torch.load(refuse_link(path), map_location="cpu", weights_only=True, mmap=True)
    except Exception:  # noqa: BLE001  (any failure to read it back keeps the fallback)
        return False
    previous.unlink()
    return True


def plain_state(value: Any) -> Any:
    """``value`` with every numpy value made loadable by ``weights_only=True``: an array becomes
    a tensor (its bits, dtype and shape kept), a numpy scalar the Python number it holds; dicts,
    lists and tuples are walked, anything else is kept (tensors, plain numbers and strings)."""
    if isinstance(value, dict):
        return {k: plain_state(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        items = [plain_state(v) for v in value]
        return type(value)(*items) if hasattr(value, "_fields") else type(value)(items)
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    return value


_BLOCKED_GLOBAL = re.compile(r"GLOBAL (\S+)")


def _refused(path: Path, exc: Exception) -> SerlfdError:
    """The one line for a checkpoint the safe loader would not unpickle."""
    found = _BLOCKED_GLOBAL.search(str(exc))
    what = f" (it asks to build {found.group(1).rstrip('.,')})" if found else ""
    return SerlfdError(
        f"refused: this checkpoint holds more than tensors and plain data{what}, which loading "
        "it could run as code; serlfd never writes such a file, so it was not loaded (nor the "
        "previous one): check who wrote into this run folder",
        path=path,
    )


def refuse_unsafe_checkpoint(run_dir: Path) -> None:
    """Before a resume prints anything or opens its tracker: the checkpoint it would load (the
    newest readable one) names nothing but tensors and plain data, read from the pickle alone
    (no tensor data). A file that does not parse is left to ``load_checkpoint`` (its fallback)."""
    for name in (CHECKPOINT, PREVIOUS_CHECKPOINT):
        path = run_dir / name
        if not path.is_file():
            continue
        try:
            unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(path)
        except Exception:  # noqa: BLE001 - unreadable: load_checkpoint falls back and reports
            continue
        if unsafe:
            raise _refused(path, ValueError(f"GLOBAL {unsafe[0]}"))
        return


def load_checkpoint(run_dir: Path) -> tuple[dict[str, Any], Path]:
    """The newest readable checkpoint of a run folder; a corrupt one falls back to the previous.

    Loaded with ``weights_only=True``. Raises SerlfdError naming every file tried when none is
    usable (a run never silently restarts from scratch), and at once for a file that holds
    anything but tensors and plain data (a crafted pickle: see the module docstring).
    """
    problems = []
    for name in (CHECKPOINT, PREVIOUS_CHECKPOINT):
        path = refuse_link(run_dir / name)
        if not path.exists():
            problems.append(f"{name}: missing")
            continue
        try:
            try:
                state = torch.load(path, map_location="cpu", weights_only=True)
            except pickle.UnpicklingError as exc:  # nothing ran; a file that names a global
                if _BLOCKED_GLOBAL.search(str(exc)):  # to build was crafted, not damaged
                    raise _refused(path, exc) from None
                # damaged: say how, without torch's advice to load it unsafely
                found = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", str(exc))
                raise pickle.UnpicklingError(found.group(1) if found else "damaged") from None
            if not isinstance(state, dict) or "episode" not in state:
                raise ValueError("not a serlfd checkpoint")
            if problems:
                warnings.warn(
                    f"{run_dir / CHECKPOINT} unusable ({problems[-1]}); resuming from {path}",
                    stacklevel=2,
                )
            return state, path
        except SerlfdError:
            raise
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, not raised
            problems.append(
                f"{name}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            )
    raise SerlfdError(f"no usable checkpoint to resume from ({'; '.join(problems)})", path=run_dir)


def stopped_error(key: str, value: float, when: str, run_dir: Path) -> SerlfdError:
    """The one line that stops a run whose ``key`` became ``value`` (NaN or inf) at ``when``."""
    kept = (
        f"last good checkpoint kept in {run_dir}"
        if (Path(run_dir) / CHECKPOINT).exists()
        else f"no checkpoint was written yet in {run_dir}"
    )
    return SerlfdError(f"{key} became {value} at {when}; stopped, {kept}", field=key)


def check_finite(metrics: dict[str, float], episode: int, run_dir: Path) -> None:
    """A NaN or inf in an episode's metrics stops the run, naming the metric and the episode."""
    for key, value in metrics.items():
        if not np.isfinite(value):
            raise stopped_error(key, value, f"episode {episode}", run_dir)


def check_writable(folder: Path) -> None:
    """Fail before training when the results folder cannot be written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe_writable(folder)
    except OSError as exc:
        raise SerlfdError(
            f"cannot write the results folder ({exc.strerror or exc})", path=folder
        ) from None
