"""A study's ledger: every finished run, episode by episode, committed beside its results.

``results/<study>/ledger/`` holds two files per run, named after the cell
(``<domain>__<agent>__<arm>__seed<seed>``):

- ``.csv.gz``: the run's history, one row per episode (``score``, ``score_100``, the SE-Net's
  diagnostics, the agent's losses, ...), gzip with mtime 0. Every float is written exactly (the
  shortest text that reads back to the same double), so that ``serlfd study verify`` compares a
  rerun bit for bit; entries made before that (``history_format`` ``%.6g``) hold 6 significant
  digits;
- ``.json``: the entry: panel, arm, variant, seed, the recipe's digest and every resolved field,
  the commit that trained it, its wall time, its MLflow run id, the SHA-256 of the history, and
  the machine it ran on (``serlfd_cli.system.numerics.record``: CPU, ISA flags, numerics mode and
  settings, threads, library versions; none for entries made before it was recorded).

The JSON is written last, each file through a temporary name and an atomic rename, so a kill
mid-write leaves the ledger as it was (at most an orphan history that the next write replaces);
an entry exists only when its JSON does and its history has the hash it names. The same run
gives the same bytes, so rewriting an unchanged ledger changes nothing in git. Ledgers made on
several machines merge by union (:meth:`Ledger.merge`): the files are per run, so a second copy
of one run is the same two files; a run whose digest or history differs is refused.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from serlfd_cli.errors import SerlfdError
from serlfd_cli.studies.schema import Cell
from serlfd_cli.system.files import write_atomic

FLOAT_FORMAT = "%.6g"  # the entries made before exact histories
EXACT = "exact"


@dataclass(frozen=True)
class Entry:
    """One finished run in a ledger (the ``.json`` file)."""

    panel: str
    arm: str
    seed: int
    variant: str
    digest: str
    recipe: dict[str, Any]  # dotted field -> value, every resolved setting
    episodes: int
    history_sha256: str
    commit: str = "unknown"
    wall_seconds: float | None = None
    run_id: str | None = None
    source: str = "serlfd study run"
    extra: dict[str, Any] = field(default_factory=dict)
    machine: dict[str, Any] | None = None  # numerics.record() of the process that trained it
    history_format: str = FLOAT_FORMAT  # EXACT, or the printf format of an older entry

    @property
    def cell(self) -> Cell:
        return Cell(self.panel, self.arm, self.seed)


def stem(cell: Cell) -> str:
    domain, agent = cell.panel.split("/")
    return f"{domain}__{agent}__{cell.arm}__seed{cell.seed}"


def history_bytes(history: pd.DataFrame, float_format: str = FLOAT_FORMAT) -> bytes:
    """The history as gzip'd CSV, byte-stable: episode first, columns sorted, all-NaN ones out;
    floats exact (``EXACT``) or in ``float_format``."""
    frame = history.dropna(axis=1, how="all")
    columns = ["episode"] + sorted(c for c in frame.columns if c != "episode")
    frame = frame[columns].sort_values("episode")
    text = frame.to_csv(
        index=False,
        float_format=None if float_format == EXACT else float_format,
        lineterminator="\n",
    )
    out = io.BytesIO()
    with gzip.GzipFile(fileobj=out, mode="wb", mtime=0, filename="") as gz:
        gz.write(text.encode())
    return out.getvalue()


def changed_fields(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The dotted fields whose values differ (or exist on one side only), sorted."""
    return sorted(k for k in set(old) | set(new) if old.get(k, "<unset>") != new.get(k, "<unset>"))


def _atomic_write(path: Path, data: bytes) -> None:
    write_atomic(path, data)


PANEL = re.compile(r"[a-z0-9][a-z0-9-]*/[a-z0-9][a-z0-9-]*")
ARM = re.compile(r"[a-z0-9][a-z0-9-]*")
MAX_SEED = 2**32 - 1
# The columns the statistics read: never NaN or infinite in an entry's history.
SCORE_COLUMNS = ("score", "score_100")


def check_entry(entry: Entry, path: Path, study=None) -> None:
    """An entry is data from someone else (a merged ledger): its panel, arm and seed must match
    a strict pattern (they build file names) and the study (when given), and its file must be
    named after its cell. One line naming the file and the field otherwise."""
    if not isinstance(entry.panel, str) or not PANEL.fullmatch(entry.panel):
        raise SerlfdError(f"not a panel: {entry.panel!r}", path=path, field="panel")
    if not isinstance(entry.arm, str) or not ARM.fullmatch(entry.arm):
        raise SerlfdError(f"not an arm label: {entry.arm!r}", path=path, field="arm")
    seed = entry.seed
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        shown = repr(seed) if len(repr(seed)) < 40 else repr(seed)[:37] + "..."
        raise SerlfdError(f"not a seed (0 to 2**32-1): {shown}", path=path, field="seed")
    if study is not None:
        if entry.panel not in study.panels:
            raise SerlfdError(
                f"{study.name} has no panel {entry.panel!r}", path=path, field="panel"
            )
        labels = [a.label for a in study.arms]
        if entry.arm not in labels:
            raise SerlfdError(f"{study.name} has no arm {entry.arm!r}", path=path, field="arm")
    if path.name != f"{stem(entry.cell)}.json":
        raise SerlfdError(f"the file is not named after its cell ({stem(entry.cell)})", path=path)


def check_history(data: bytes, path: Path) -> None:
    """A history's score columns hold finite numbers only."""
    try:
        frame = pd.read_csv(io.BytesIO(data), compression="gzip")
    except (ValueError, OSError, EOFError) as exc:
        raise SerlfdError(f"not a readable history ({exc})", path=path) from None
    for column in SCORE_COLUMNS:
        if column in frame and not np.isfinite(frame[column].to_numpy(dtype=float)).all():
            raise SerlfdError("a NaN or infinite value in the history", path=path, field=column)


class Ledger:
    """The ledger folder of one study (see the module docstring); ``study``: the study it
    belongs to, against which every entry is checked."""

    def __init__(self, folder: str | Path, study=None):
        self.folder = Path(folder)
        self.study = study

    def entries(self) -> dict[Cell, Entry]:
        """Every complete entry, by cell; a JSON whose history is missing or has another hash, a
        field that does not fit (``check_entry``) or a second entry of one cell is refused with
        one line naming the file."""
        out: dict[Cell, Entry] = {}
        for path in sorted(self.folder.glob("*.json")):
            try:
                entry = Entry(**json.loads(path.read_text(encoding="utf-8")))
            except (OSError, ValueError, TypeError) as exc:
                raise SerlfdError(f"not a ledger entry ({exc})", path=path) from None
            check_entry(entry, path, self.study)
            if entry.cell in out:
                raise SerlfdError(f"a second entry of {entry.cell}", path=path)
            history = path.with_suffix(".csv.gz")
            if not history.is_file() or history.is_symlink():
                raise SerlfdError("the entry's history is missing", path=history)
            data = history.read_bytes()
            if hashlib.sha256(data).hexdigest() != entry.history_sha256:
                raise SerlfdError(
                    "the history's SHA-256 is not the one its entry names", path=history
                )
            out[entry.cell] = entry
        return out

    def history(self, entry: Entry) -> pd.DataFrame:
        path = self.folder / f"{stem(entry.cell)}.csv.gz"
        try:
            return pd.read_csv(path)
        except (OSError, ValueError, EOFError) as exc:
            raise SerlfdError(f"not a readable history ({exc})", path=path) from None

    def histories(self) -> pd.DataFrame:
        """Every entry's history in the long form of ``load_histories`` (``variant`` = the arm's
        label, ``base_variant`` = its variant, ``run_id`` = the cell's stem)."""
        frames = []
        for cell, entry in sorted(self.entries().items()):
            frame = self.history(entry)
            frame.insert(0, "run_id", stem(cell))
            frame.insert(0, "seed", cell.seed)
            frame.insert(0, "base_variant", entry.variant)
            frame.insert(0, "variant", cell.arm)
            frame.insert(0, "agent", cell.agent)
            frame.insert(0, "domain", cell.domain)
            frames.append(frame)
        if not frames:
            return pd.DataFrame(
                columns=["domain", "agent", "variant", "base_variant", "seed", "run_id", "episode"]
            )
        return pd.concat(frames, ignore_index=True)

    def check(self, cell: Cell, digest: str, recipe: dict[str, Any]) -> Entry | None:
        """The cell's entry when its digest matches; None when there is none; a one-line refusal
        naming the arm and the changed fields when the study's recipe is no longer the ledger's."""
        entry = self.entries().get(cell)
        if entry is None or entry.digest == digest:
            return entry
        fields = changed_fields(entry.recipe, recipe) or ["(a field the digest hashes)"]
        shown = ", ".join(
            f"{k} {entry.recipe.get(k, '<unset>')!r} -> {recipe.get(k, '<unset>')!r}"
            for k in fields[:3]
        )
        raise SerlfdError(
            f"arm {cell.arm!r} ({cell.panel}, seed {cell.seed}): the recipe is not the one the "
            f"ledger's run was trained with: {shown}; restore it, or give the arm a new label",
            path=self.folder / f"{stem(cell)}.json",
            field=fields[0],
        )

    def add(self, entry: Entry, history: pd.DataFrame | bytes) -> bool:
        """Write one run; True when written, False when the ledger already holds these bytes.

        A second run of the same cell (a different history) or a different digest is refused."""
        data = (
            history if isinstance(history, bytes) else history_bytes(history, entry.history_format)
        )
        sha = hashlib.sha256(data).hexdigest()
        entry = Entry(**(asdict(entry) | {"history_sha256": sha}))
        have = self.entries().get(entry.cell)
        where = self.folder / f"{stem(entry.cell)}.json"
        if have is not None:
            if have.digest != entry.digest:
                raise SerlfdError(
                    f"digest clash for {entry.cell}: the ledger has {have.digest}, the new run "
                    f"{entry.digest}; fields: {', '.join(changed_fields(have.recipe, entry.recipe))}",
                    path=where,
                )
            if have.history_sha256 != sha:
                raise SerlfdError(
                    f"duplicate run of {entry.cell} with another history (run {entry.run_id} "
                    f"against the ledger's {have.run_id}); keep one",
                    path=where,
                )
            return False
        self.folder.mkdir(parents=True, exist_ok=True)
        _atomic_write(self.folder / f"{stem(entry.cell)}.csv.gz", data)
        text = json.dumps(asdict(entry), sort_keys=True, indent=1, default=str) + "\n"
        _atomic_write(where, text.encode())
        return True

    def merge(self, other: str | Path) -> tuple[int, int]:
        """Union with another ledger folder (another machine's): (added, already here). Every
        entry is checked first, so a clash refuses the whole merge before anything is written."""
        theirs = Ledger(other, self.study)
        incoming = theirs.entries()
        if not incoming and not Path(other).is_dir():
            raise SerlfdError("no ledger folder here", path=other)
        mine = self.entries()
        for cell, entry in incoming.items():
            have = mine.get(cell)
            if have is not None and (
                have.digest != entry.digest or have.history_sha256 != entry.history_sha256
            ):
                kind = "digest clash" if have.digest != entry.digest else "duplicate run"
                raise SerlfdError(
                    f"{kind} for {cell}: this ledger's run differs from the one in {other}",
                    path=self.folder / f"{stem(cell)}.json",
                )
        histories = {}
        for cell, entry in sorted(incoming.items()):  # every check before anything is written
            path = theirs.folder / f"{stem(cell)}.csv.gz"
            data = path.read_bytes()  # the very bytes whose SHA-256 is checked, then written
            if hashlib.sha256(data).hexdigest() != entry.history_sha256:
                raise SerlfdError("the history's SHA-256 is not the one its entry names", path=path)
            check_history(data, path)
            histories[cell] = data
        added = 0
        for cell, entry in sorted(incoming.items()):
            added += self.add(entry, histories[cell])
        return added, len(incoming) - added
