"""``serlfd prune``: the checkpoints of finished runs, removed once nothing needs them.

A run folder keeps its checkpoint (and, while it trains, the previous one as a fallback) so that
a killed run resumes. Once the run has finished, its history is in the MLflow store, its weights
in ``weights.pt``, and, when a study ran it, its entry in that study's ledger: the checkpoints are
only disk. A folder is pruned only when all of this is checked:

- it is a run folder serlfd wrote (``run.json`` readable, no link where its files are);
- nobody holds its tracking lock (a run in progress, or a ``sync``);
- its MLflow run is FINISHED in the store (an unrecorded finish, a killed or failed run: kept);
- when ``study run`` trained it (a cell of a study, with that study's progress file), that
  study's ledger holds it.

Only ``checkpoint.pt`` and ``checkpoint.prev.pt`` are removed (``--keep-final`` keeps the first);
the weights, recordings, spool and ``run.json`` stay, and nothing else is touched.
"""

from __future__ import annotations

import fcntl
import os
from dataclasses import dataclass, field
from pathlib import Path

from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid.checkpoints import CHECKPOINT, PREVIOUS_CHECKPOINT
from serlfd_cli.system.files import LinkRefused

LOCK = "tracking.lock"


@dataclass
class Folder:
    run_dir: Path
    files: list[Path] = field(default_factory=list)  # what prune removes
    kept: str | None = None  # why nothing is removed

    @property
    def size(self) -> int:
        return sum(p.stat().st_size for p in self.files)


def _in_progress(run_dir: Path) -> bool:
    lock = run_dir / LOCK
    if lock.is_symlink():
        raise LinkRefused(lock)
    if not lock.exists():
        return False
    fd = os.open(lock, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # (closing releases the lock this took)
    return False


def study_cells() -> dict[tuple[str, str, int, str], str]:
    """(panel, label, seed, recipe digest) -> the study it is a cell of."""
    from serlfd_cli.studies.schema import list_studies

    cells = {}
    for study in list_studies():
        for cell in study.cells:
            cells[(cell.panel, cell.arm, cell.seed, study.recipe(cell).digest())] = study.name
    return cells


def _study_ran(results: Path, study: str, panel: str, info: dict) -> bool:
    """Whether ``study run`` trained this cell here (its progress file), not a plain train."""
    from serlfd_cli.grid.progress import PROGRESS_DIR, progress_file_name

    name = progress_file_name(f"{panel} {info['label']}", int(info["seed"]))
    return (Path(results) / PROGRESS_DIR / f"study-{study}" / name).exists()


def ledger_run_ids(results: Path) -> set[str]:
    import json

    ids = set()
    for path in Path(results).glob("*/ledger/*.json"):
        try:
            run_id = json.loads(path.read_text(encoding="utf-8")).get("run_id")
        except (OSError, ValueError):
            continue
        if run_id:
            ids.add(str(run_id))
    return ids


def plan(results: Path, tracking_uri: str | None = None, keep_final: bool = False) -> list[Folder]:
    """Every run folder of ``results/runs``, with what prune would remove or why it keeps it."""
    from serlfd_cli.grid.runner import read_run_info
    from serlfd_cli.tracking.lookup import store_missing
    from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri, with_retry

    runs = Path(results) / "runs"
    if not runs.is_dir():
        raise SerlfdError("no run folders here", path=runs)
    uri = resolve_tracking_uri(results, tracking_uri)
    client = None if store_missing(uri) else open_client(uri)
    cells, ledgered = None, ledger_run_ids(results)
    out = []
    for run_dir in sorted(runs.iterdir()):
        folder = Folder(run_dir)
        out.append(folder)
        if run_dir.is_symlink() or not run_dir.is_dir():
            folder.kept = "not a folder serlfd wrote (a link or a file)"
            continue
        try:
            recipe, info = read_run_info(run_dir)
            if _in_progress(run_dir):
                folder.kept = "in use (its tracking lock is held)"
                continue
        except SerlfdError as exc:
            folder.kept = f"not a run folder serlfd can read ({exc.message})"
            continue
        if not info.get("run_id") or client is None:
            folder.kept = "not tracked: its finish is not recorded"
            continue
        try:
            status = with_retry(client.get_run, info["run_id"]).info.status
        except Exception:  # noqa: BLE001  (a run the store does not have)
            folder.kept = "its run is not in the store"
            continue
        if status != "FINISHED":
            folder.kept = f"not finished (its run is {status})"
            continue
        if cells is None:
            cells = study_cells()
        panel = f"{recipe.domain}/{recipe.agent}"
        study = cells.get((panel, info["label"], int(info["seed"]), recipe.digest()))
        ran_it = study is not None and _study_ran(results, study, panel, info)
        if ran_it and info["run_id"] not in ledgered:
            folder.kept = f"a run of study {study} that its ledger does not hold yet"
            continue
        names = [PREVIOUS_CHECKPOINT] if keep_final else [CHECKPOINT, PREVIOUS_CHECKPOINT]
        for name in names:
            path = run_dir / name
            if path.is_file() and not path.is_symlink():
                folder.files.append(path)
        if not folder.files:
            folder.kept = "no checkpoint left"
    return out


def prune(folders: list[Folder]) -> int:
    """Remove the planned files; the bytes freed."""
    freed = 0
    for folder in folders:
        for path in folder.files:
            size = path.stat().st_size
            path.unlink()
            freed += size
    return freed
