"""``serlfd study verify``: rerun a ledger's runs and compare their histories bit for bit.

Each selected entry's cell (its study recipe, variant and seed) trains again for its first K
episodes in a fresh process, under the numerics mode and thread count its machine record names
(native for an entry made before machines were recorded), in a temporary run folder with nothing
tracked. Its per-episode history is written as the ledger writes one and compared with the
ledger's, column by column and episode by episode: exactly for an exact history, at the 6
significant digits an older entry holds. Wall-clock columns are not in a history. Nothing is
written to the ledger or the store.

The default K (``DEFAULT_EPISODES``) is past Algorithm 1's setup (pretraining and the random
rollouts, before episode 1) and ten episodes in which the policy acts and the agent learns, so a
verify checks learning, not only the env and the random draws.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from serlfd_cli.errors import SerlfdError
from serlfd_cli.studies.ledger import EXACT, Entry, Ledger, history_bytes, stem
from serlfd_cli.studies.schema import Cell, load_study, study_path
from serlfd_cli.system import numerics

DEFAULT_EPISODES = 10


def parse_episodes(text: str) -> int | None:
    """``--episodes``: a positive count, or ``all`` (None)."""
    if text.strip().lower() == "all":
        return None
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise SerlfdError(f"give a positive number or all, got {text!r}", field="--episodes")
    return count


def say_verdict(verdict: Verdict, say) -> None:
    """The verdict's line, then what differs between the two machines' records."""
    say(verdict.line())
    for difference in verdict.machines:
        say(f"  machine {difference}")


@dataclass
class Verdict:
    """One rerun against its ledger entry."""

    cell: Cell
    episodes: int  # how many were compared
    first_difference: tuple[int, str, str, str] | None  # (episode, metric, ledger's, rerun's)
    machines: list[str] = field(default_factory=list)  # what differs between the two records

    @property
    def identical(self) -> bool:
        return self.first_difference is None

    def line(self) -> str:
        where = f"{self.cell.panel} {self.cell.arm} seed {self.cell.seed}"
        if self.first_difference is None:
            return f"{where}: identical through episode {self.episodes}"
        episode, metric, a, b = self.first_difference
        return f"{where}: differs from episode {episode}: {metric}, {a} vs {b}"


def compare(ledger_csv: bytes, rerun_csv: bytes, episodes: int) -> tuple[int, str, str, str] | None:
    """The first (episode, metric, ledger's text, rerun's text) where two histories as the
    ledger writes them differ in their first ``episodes`` episodes; None when none does. A
    column that one side lacks reads as empty (NaN) there."""
    mine, theirs = (
        pd.read_csv(io.BytesIO(data), compression="gzip", dtype=str, keep_default_na=False)
        for data in (ledger_csv, rerun_csv)
    )
    mine = mine[mine.episode.astype(int) <= episodes].reset_index(drop=True)
    theirs = theirs[theirs.episode.astype(int) <= episodes].reset_index(drop=True)
    if len(theirs) < len(mine):
        return (len(theirs) + 1, "episode", "logged", "missing")
    columns = ["episode"] + sorted((set(mine.columns) | set(theirs.columns)) - {"episode"})
    for row in range(len(mine)):
        for column in columns:
            a = mine.at[row, column] if column in mine else ""
            b = theirs.at[row, column] if column in theirs else ""
            if a != b:
                return (int(mine.at[row, "episode"]), column, a or "NaN", b or "NaN")
    return None


def _rerun(job: dict[str, Any], mode: str) -> dict[str, Any]:
    """A run's first episodes trained again in a fresh process, under ``mode`` (numerics are
    read when numpy and torch load): its history rows and its machine record. ``job``: the
    recipe (as JSON), variant, seed, label, demos folder, episodes and threads."""
    env = dict(os.environ)
    env[numerics.MODE_ENV] = mode
    out = subprocess.run(
        [sys.executable, "-c", "from serlfd_cli.studies.verify import _child; _child()"],
        input=json.dumps(job),
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise SerlfdError(f"the rerun of seed {job['seed']} failed: {last}", field="verify")
    return json.loads(out.stdout.strip().splitlines()[-1])


def job_for(recipe, variant: str, seed: int, label: str, episodes: int, machine, demos=None):
    """What ``_child`` reruns: the recipe as the run had it, and the run's thread count."""
    return {
        "recipe": recipe.model_dump(mode="json"),
        "variant": variant,
        "seed": int(seed),
        "label": label,
        "demos": demos,
        "episodes": int(episodes),
        "threads": int((machine or {}).get("threads", 1)),
    }


class _Enough(Exception):
    """The rerun has the episodes it was asked for."""


def _child() -> None:
    """In the rerun's own process: train the job on stdin, stop after its episodes, print JSON."""
    import torch

    from serlfd_cli.grid.train import train
    from serlfd_cli.recipes import Recipe
    from serlfd_cli.variants import get_variant

    job = json.loads(sys.stdin.read())
    recipe = Recipe.model_validate(job["recipe"])
    numerics.check(recipe.train.precision)
    torch.set_flush_denormal(True)  # as every run does (grid/runner.py)
    torch.set_num_threads(job["threads"])
    rows: list[dict[str, float]] = []

    def keep(episode: int, metrics: dict[str, float]) -> None:
        rows.append({"episode": episode, **metrics})
        if episode >= job["episodes"]:
            raise _Enough

    with tempfile.TemporaryDirectory(prefix="serlfd-verify-") as folder:
        try:
            train(recipe, get_variant(job["variant"]), job["seed"], Path(folder),
                  progress=keep, label=job["label"], demos=job["demos"])  # fmt: skip
        except _Enough:
            pass
    print(json.dumps({"rows": rows, "machine": numerics.record(job["threads"])}))


def rerun_csv(rows: list[dict[str, float]], float_format: str) -> bytes:
    """A rerun's rows as the ledger writes a history (its columns, its float format)."""
    from serlfd_cli.plots.data import ALL_METRICS

    frame = pd.DataFrame(rows).reindex(columns=["episode", *ALL_METRICS]).astype("float64")
    frame["episode"] = frame["episode"].astype("int64")
    return history_bytes(frame, float_format)


def verify_entry(study, ledger: Ledger, entry: Entry, episodes: int | None) -> Verdict:
    """Rerun one entry (``episodes``: its first K; None: all of them) and compare."""
    want = entry.episodes if episodes is None else min(episodes, entry.episodes)
    recipe = study.recipe(entry.cell)
    job = job_for(recipe, entry.variant, entry.seed, entry.arm, want, entry.machine)
    got = _rerun(job, (entry.machine or {}).get("numerics", "native"))
    path = ledger.folder / f"{stem(entry.cell)}.csv.gz"
    difference = compare(path.read_bytes(), rerun_csv(got["rows"], entry.history_format), want)
    machines = numerics.differences(entry.machine, got["machine"]) if difference else []
    return Verdict(entry.cell, want, difference, machines)


def verify_run(
    run_dir: Path, results: Path, tracking_uri: str | None, episodes: int | None
) -> Verdict:
    """Rerun one run folder's seed and compare it with the history its MLflow run holds."""
    from serlfd_cli.grid.runner import read_run_info
    from serlfd_cli.plots.data import ALL_METRICS, run_history
    from serlfd_cli.studies.run import machine_of
    from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri, with_retry

    recipe, info = read_run_info(Path(run_dir))
    if not info.get("run_id"):
        raise SerlfdError("the run was not tracked: no history to compare with", path=run_dir)
    client = open_client(resolve_tracking_uri(results, tracking_uri))
    run = with_retry(client.get_run, info["run_id"])
    history = run_history(client, run)
    if history is None:
        raise SerlfdError(f"run {info['run_id']} logged no metrics", path=run_dir)
    logged = len(history)
    want = logged if episodes is None else min(episodes, logged)
    machine = machine_of(run)
    job = job_for(
        recipe, info["variant"], info["seed"], info["label"], want, machine, info["demos"]
    )
    got = _rerun(job, (machine or {}).get("numerics", "native"))
    mine = history_bytes(history[["episode", *ALL_METRICS]], EXACT)
    difference = compare(mine, rerun_csv(got["rows"], EXACT), want)
    machines = numerics.differences(machine, got["machine"]) if difference else []
    cell = Cell(f"{recipe.domain}/{recipe.agent}", info["label"], int(info["seed"]))
    return Verdict(cell, want, difference, machines)


def verify_study(
    name: str,
    results: Path,
    arms: list[str] | None = None,
    seeds: list[int] | None = None,
    episodes: int | None = DEFAULT_EPISODES,
    say=print,
) -> list[Verdict]:
    """Verify every selected entry of the study's ledger, printing a line (and, where it
    differs, what differs between the machines) as each ends."""
    from serlfd_cli.studies.run import _cell_filter, ledger_for

    study = load_study(study_path(name))
    wanted = set(_cell_filter(study, arms, None, seeds))
    ledger = ledger_for(study, results)
    entries = [e for cell, e in sorted(ledger.entries().items()) if cell in wanted]
    if not entries:
        raise SerlfdError(f"no ledger entry of {name} to verify", path=ledger.folder)
    verdicts = []
    for entry in entries:
        recipe = study.recipe(entry.cell)
        ledger.check(entry.cell, recipe.digest(), recipe.flat_params())  # same recipe, or refused
        verdict = verify_entry(study, ledger, entry, episodes)
        say_verdict(verdict, say)
        if entry.history_format != EXACT:
            say(f"  (its history holds {entry.history_format} digits: compared at that precision)")
        if entry.machine is None and not verdict.identical:
            say("  the ledger's run recorded no machine: it was made in native mode")
        verdicts.append(verdict)
    return verdicts
