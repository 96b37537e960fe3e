"""``serlfd study run | status``: train what a study's ledger lacks, on the grid of ``ablate``.

``run`` first settles every cell without training:

1. a cell in the ledger with the study's digest is done; one with another digest is refused
   (``Ledger.check``: the arm and the changed field, in one line);
2. a cell that a ``reuse`` study's ledger holds with the same digest is copied from there;
3. a cell whose finished run is in the MLflow store (same panel, label, seed, profile and
   digest: a run started by ``serlfd ablate`` or by a killed ``study run``) is brought in.

What is left runs through ``grid.ablate.plan`` and ``grid.ablate.execute`` (process pool or Ray,
resumable, Ctrl-C safe, live progress), two cells at a time on this 2-core machine, seed by seed;
each finished run is written to the ledger as soon as it ends.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from serlfd_cli.errors import SerlfdError
from serlfd_cli.studies.ledger import EXACT, Entry, Ledger, stem
from serlfd_cli.studies.schema import Cell, Study, load_study, study_path


def ledger_for(study: Study | str, results: Path) -> Ledger:
    name = study if isinstance(study, str) else study.name
    return Ledger(Path(results) / name / "ledger", None if isinstance(study, str) else study)


@dataclass
class Plan:
    """Every cell of a study, settled: done (in the ledger), copied (from a reused ledger),
    found (finished in the store), and the ones still to run."""

    study: Study
    recipes: dict[Cell, Any]
    done: list[Cell]
    copied: list[Cell]
    found: list[Cell]
    missing: list[Cell]


def _cell_filter(
    study: Study,
    arms: list[str] | None,
    panels: list[str] | None,
    seeds: list[int] | None = None,
):
    every_seed = sorted({c.seed for c in study.cells})
    for name, given, known in (
        ("--arms", arms, [a.label for a in study.arms]),
        ("--panels", panels, study.panels),
        ("--seeds", seeds, every_seed),
    ):
        for value in given or []:
            if value not in known:
                raise SerlfdError(
                    f"{study.name} has no {name[2:-1]} {value!r}; it has "
                    + ", ".join(map(str, known)),
                    field=name,
                )
    return [
        c
        for c in study.cells
        if (arms is None or c.arm in arms)
        and (panels is None or c.panel in panels)
        and (seeds is None or c.seed in seeds)
    ]


def commit_of() -> str:
    from serlfd_cli.tracking.mlflow import git_state

    commit, dirty = git_state()
    return commit if dirty in ("false", "False", "0", "") else f"{commit}+dirty"


def entry_for(study: Study, cell: Cell, recipe, **extra) -> Entry:
    return Entry(
        panel=cell.panel,
        arm=cell.arm,
        seed=cell.seed,
        variant=study.arm(cell.arm).variant,
        digest=recipe.digest(),
        recipe=recipe.flat_params(),
        episodes=recipe.train.episodes,
        history_sha256="",
        **extra,
    )


def finished_in_store(client, cell: Cell, profile: str, digest: str):
    """The newest FINISHED seed run of this cell (by label, seed, profile and digest), or None."""
    from serlfd_cli.tracking import (
        AGENT_TAG,
        DOMAIN_TAG,
        KIND_SEED,
        KIND_TAG,
        LABEL_TAG,
        PROFILE_TAG,
        RECIPE_DIGEST_TAG,
        SEED_TAG,
    )
    from serlfd_cli.tracking.mlflow import experiment_name, with_retry

    exp = with_retry(client.get_experiment_by_name, experiment_name(cell.domain, cell.agent))
    if exp is None:
        return None
    tags = {
        KIND_TAG: KIND_SEED,
        DOMAIN_TAG: cell.domain,
        AGENT_TAG: cell.agent,
        SEED_TAG: str(cell.seed),
        PROFILE_TAG: profile,
        LABEL_TAG: cell.arm,
        RECIPE_DIGEST_TAG: digest,
    }
    filters = [f"tags.`{k}` = '{v}'" for k, v in tags.items()]
    filters.append("attributes.status = 'FINISHED'")
    runs = with_retry(
        client.search_runs,
        [exp.experiment_id],
        filter_string=" and ".join(filters),
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return runs[0] if runs else None


def bring_in(
    ledger: Ledger,
    study: Study,
    cell: Cell,
    recipe,
    client,
    run,
    wall: float | None = None,
    run_dir: Path | None = None,
) -> bool:
    """Write a finished store run of ``cell`` into the ledger; ``wall``: its training loop's
    seconds (else the run's start to end in the store). For a study with ``eval_episodes``, the
    run in ``run_dir`` is evaluated first (``serlfd eval``) and the entry holds the result."""
    from serlfd_cli.plots.data import ALL_METRICS, run_history
    from serlfd_cli.tracking import GIT_COMMIT_TAG, GIT_DIRTY_TAG

    history = run_history(client, run)
    if history is None:
        raise SerlfdError(f"{cell}: run {run.info.run_id} logged no metrics", field="ledger")
    history = history[["episode", *ALL_METRICS]]
    if len(history) != recipe.train.episodes or history.score_100.isna().any():
        raise SerlfdError(
            f"{cell}: the store holds {len(history)} of run {run.info.run_id}'s "
            f"{recipe.train.episodes} episodes; `serlfd sync` its run folder, then rerun",
            field="ledger",
        )
    if wall is None and run.info.end_time and run.info.start_time:
        wall = (run.info.end_time - run.info.start_time) / 1000
    commit = run.data.tags.get(GIT_COMMIT_TAG, "unknown")
    if run.data.tags.get(GIT_DIRTY_TAG) in ("true", "True", "1"):
        commit += "+dirty"
    entry = entry_for(
        study,
        cell,
        recipe,
        commit=commit,
        wall_seconds=wall,
        run_id=run.info.run_id,
        machine=machine_of(run),
        history_format=EXACT,
    )
    if study.eval_episodes and run_dir is not None:
        entry.extra["eval"] = eval_record(Path(run_dir), study.eval_episodes)
    return ledger.add(entry, history)


def eval_record(run_dir: Path, episodes: int) -> dict[str, float]:
    """``serlfd eval`` of a finished run, on one torch thread (as its training ran)."""
    import torch

    from serlfd_cli.grid.evaluate import evaluate

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = evaluate(run_dir, episodes)
    finally:
        torch.set_num_threads(threads)
    return {
        "episodes": episodes,
        "seed": result.seed,
        "score_mean": result.mean,
        "score_std": result.std,
        "success_rate": result.success_rate,
    }


def machine_of(run) -> dict[str, Any] | None:
    """The machine record a run's tags hold (``numerics.record``), with the one it was last
    resumed on where that differs; None for a run that recorded none."""
    from serlfd_cli.tracking import MACHINE_RESUMED_TAG, MACHINE_TAG

    def read(key: str) -> dict[str, Any] | None:
        try:
            value = json.loads(run.data.tags.get(key, "null"))
        except ValueError:
            return None
        return value if isinstance(value, dict) else None

    started, resumed = read(MACHINE_TAG), read(MACHINE_RESUMED_TAG)
    if started is not None and resumed is not None and resumed != started:
        started = started | {"resumed_on": resumed}
    return started


def job_key(job) -> tuple[str, str, str, int]:
    return (job.recipe["domain"], job.recipe["agent"], job.label, int(job.seed))


def settle(
    name: str,
    results: Path = Path("results"),
    tracking_uri: str | None = None,
    arms: list[str] | None = None,
    panels: list[str] | None = None,
    use_store: bool = True,
    seeds: list[int] | None = None,
) -> Plan:
    """Settle every cell (see the module docstring); writes copied and found runs to the ledger."""
    study = load_study(study_path(name))
    cells = _cell_filter(study, arms, panels, seeds)
    ledger = ledger_for(study, results)
    recipes = {cell: study.recipe(cell) for cell in cells}
    done, copied, found, missing = [], [], [], []
    for cell in cells:
        recipe = recipes[cell]
        if ledger.check(cell, recipe.digest(), recipe.flat_params()) is not None:
            done.append(cell)
        else:
            missing.append(cell)
    for other in study.reuse:
        theirs = ledger_for(other, results)
        their_entries = theirs.entries()
        for cell in list(missing):
            entry = their_entries.get(cell)
            if entry is not None and entry.digest == recipes[cell].digest():
                data = (theirs.folder / f"{stem(cell)}.csv.gz").read_bytes()
                ledger.add(entry, data)
                copied.append(cell)
                missing.remove(cell)
    if missing and use_store:
        from serlfd_cli.tracking.lookup import store_missing
        from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri

        uri = resolve_tracking_uri(results, tracking_uri)
        if not store_missing(uri):
            client = open_client(uri)
            for cell in list(missing):
                run = finished_in_store(client, cell, study.profile, recipes[cell].digest())
                if run is not None:
                    bring_in(ledger, study, cell, recipes[cell], client, run)
                    found.append(cell)
                    missing.remove(cell)
    return Plan(study, recipes, done, copied, found, missing)


def run_study(
    name: str,
    results: Path = Path("results"),
    workers: int | None = None,
    executor: str = "process",
    ray_address: str | None = None,
    tracking_uri: str | None = None,
    device: str = "cpu",
    arms: list[str] | None = None,
    panels: list[str] | None = None,
    seeds: list[int] | None = None,
    progress=None,
    command: str | None = None,
    say=print,
    threads: int = 1,
) -> Plan:
    """Settle the study, then train what is missing; every finished run goes to the ledger.

    ``threads``: torch threads per run, 1 by default whatever the number of workers, so that a
    study's numbers never depend on how many ran at once (and one run per core never
    oversubscribes the machine)."""
    from serlfd_cli.grid.ablate import execute, plan
    from serlfd_cli.grid.checkpoints import RUN_INFO, check_writable
    from serlfd_cli.grid.runner import removed_if_refused, resolve_device
    from serlfd_cli.tracking.mlflow import open_client, probe_store, resolve_tracking_uri

    resolve_device(device)
    uri = resolve_tracking_uri(results, tracking_uri)
    probe_store(uri)
    with removed_if_refused(Path(results)):
        check_writable(Path(results))
        settled = settle(name, results, tracking_uri, arms, panels, seeds=seeds)
    study, ledger = settled.study, ledger_for(settled.study, results)
    say(
        f"study {study.name}: {len(settled.done)} in the ledger, {len(settled.copied)} copied "
        f"from {', '.join(study.reuse) or 'no other study'}, {len(settled.found)} brought in from "
        f"the store, {len(settled.missing)} to run"
    )
    if not settled.missing:
        return settled
    warn_if_short_of_disk(Path(results), settled.missing, say)
    workers = workers or os.cpu_count() or 1
    jobs, cell_of = [], {}
    for cell in settled.missing:  # seed by seed (Study.cells' order)
        arm = study.arm(cell.arm)
        # the recipe is already the variant's (for_variant): plan() applies it again, a no-op
        cell_jobs, skipped, _ = plan(
            settled.recipes[cell],
            [arm.variant],
            [cell.seed],
            study.profile,
            Path(results),
            tracking_uri,
            workers,
            device,
            label=cell.arm,
            threads=threads,
        )
        for job in cell_jobs:  # none when it finished between settle() and now
            jobs.append(job)
            cell_of[job_key(job)] = cell
    client = open_client(uri)

    def on_done(job, result, error) -> None:
        if error is not None or result is None or result.get("interrupted"):
            return
        cell = cell_of[job_key(job)]
        info = json.loads((Path(result["run_dir"]) / RUN_INFO).read_text())
        run = client.get_run(info["run_id"])
        wall, run_dir = result.get("wall_seconds"), Path(result["run_dir"])
        bring_in(ledger, study, cell, settled.recipes[cell], client, run, wall, run_dir)
        say(f"ledger: {cell} written (score100 {result.get('score_100', float('nan')):.2f})")

    if progress is not None:
        progress.panel_labels = True  # `study status` finds a cell's file by panel and label
        jobs, on_done = progress.begin(
            jobs,
            [],
            results=Path(results),
            parent_run_id=f"study-{study.name}",
            workers=workers,
            on_done=on_done,
            tracking_uri=tracking_uri,
        )
    try:
        execute(
            jobs,
            min(workers, max(1, len(jobs))),
            executor,
            ray_address,
            on_done=on_done,
            command=command,
        )
    finally:
        if progress is not None:
            progress.end()
    return settle(name, results, tracking_uri, arms, panels, use_store=False, seeds=seeds)


def run_folder_bytes(results: Path, panel: str) -> int:
    """The most a run folder of ``panel`` holds in ``results/runs`` (0 when there is none)."""
    domain, agent = panel.split("/")
    most = 0
    for folder in (Path(results) / "runs").glob(f"{domain}_{agent}_*"):
        if folder.is_dir() and not folder.is_symlink():
            most = max(most, sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()))
    return most


def warn_if_short_of_disk(results: Path, cells: list[Cell], say=print) -> None:
    """A warning before the runs when the free space is less than they are estimated to write:
    each as much as the largest run folder of its panel here, plus a checkpoint's worth while it
    writes the next one."""
    import shutil

    from serlfd_cli.system.files import size_text

    per_panel = {c.panel: run_folder_bytes(results, c.panel) for c in cells}
    need = sum(per_panel[c.panel] * 3 // 2 for c in cells)
    free = shutil.disk_usage(results).free
    if need and free < need:
        say(
            f"warning: {size_text(free)} free on {results}, and {len(cells)} runs are estimated "
            f"to write about {size_text(need)} (as much as the largest run folder of each panel "
            "here); `serlfd prune` frees the checkpoints of finished runs"
        )


def status(name: str, results: Path = Path("results"), workers: int = 2) -> dict[str, Any]:
    """What is done (in the ledger), running (a live progress file of ``study run``) and missing,
    and an estimate of the time left: each missing cell at the mean wall time per episode of the
    ledger's runs of its panel (its arm's where there are some), ``workers`` at a time."""
    from serlfd_cli.grid.progress import PROGRESS_DIR, progress_file_name, read_progress

    study = load_study(study_path(name))
    entries = ledger_for(study, results).entries()
    folder = Path(results) / PROGRESS_DIR / f"study-{study.name}"
    rows, left = [], 0.0
    unknown = 0
    for cell in study.cells:
        entry = entries.get(cell)
        label = f"{cell.domain}/{cell.agent} {cell.arm}"
        record = read_progress(folder / progress_file_name(label, cell.seed))
        recipe_episodes = study.episodes
        if entry is not None:
            state, note = "done", f"{entry.wall_seconds or 0:.0f} s"
        elif record is not None and record.get("state") in ("setup", "training") and _alive(record):
            state = "running"
            note = f"episode {record.get('episode', 0)}/{record.get('total', '?')}"
        else:
            state, note = "missing", ""
        if state != "done":
            pace = _pace(entries, cell)
            episodes = recipe_episodes or (record or {}).get("total") or 0
            done_eps = (record or {}).get("episode", 0) if state == "running" else 0
            if pace is None or not episodes:
                unknown += 1
            else:
                left += pace * max(0, episodes - done_eps)
        rows.append({"cell": cell, "state": state, "note": note})
    return {
        "study": study,
        "machines": machines(entries),
        "rows": rows,
        "seconds_left": left / max(1, workers),
        "unknown": unknown,
    }


def machines(entries: dict[Cell, Entry]) -> list[str]:
    """Which machines and numerics modes a ledger's runs came from: ``<machine>: N runs``, the
    most runs first (an entry made before machines were recorded ran in native mode)."""
    from collections import Counter

    from serlfd_cli.system.numerics import summary

    counts = Counter(summary(e.machine) for e in entries.values())
    return [
        f"{what}: {n} run{'s' if n != 1 else ''}"
        for what, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    ]


def _alive(record: dict[str, Any]) -> bool:
    pid = record.get("pid")
    if not pid:
        return True
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError):
        return False
    return True


def _pace(entries: dict[Cell, Entry], cell: Cell) -> float | None:
    """Mean wall seconds per episode of the ledger's runs of the cell's arm (else its panel)."""
    for same in (
        lambda c: c.panel == cell.panel and c.arm == cell.arm,
        lambda c: c.panel == cell.panel,
    ):
        paces = [
            e.wall_seconds / e.episodes
            for c, e in entries.items()
            if same(c) and e.wall_seconds and e.episodes
        ]
        if paces:
            return sum(paces) / len(paces)
    return None


def import_histories(
    name: str,
    path: Path,
    results: Path = Path("results"),
    rename: dict[str, str] | None = None,
) -> tuple[int, int]:
    """Bring runs from a histories file in ``load_histories``' long form (one row per run and
    episode; ``variant`` holding the run's label) into the study's ledger: (added, not in it).
    ``rename``: old label -> the study's label. The entries say where they came from; their
    commit is unknown, their digest the study's."""
    from serlfd_cli.plots.data import ALL_METRICS

    study = load_study(study_path(name))
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError, EOFError) as exc:
        raise SerlfdError(f"not a readable histories file ({exc})", path=path) from None
    missing = {"domain", "agent", "variant", "seed", "episode", "score_100"} - set(df.columns)
    if missing:
        raise SerlfdError(f"no column {', '.join(sorted(missing))}", path=path, field="columns")
    rename = rename or {}
    df = df.assign(variant=df.variant.map(lambda v: rename.get(v, v)))
    ledger = ledger_for(study, results)
    added = 0
    cells = set(study.cells)
    for (domain, agent, label, seed), run in df.groupby(["domain", "agent", "variant", "seed"]):
        cell = Cell(f"{domain}/{agent}", label, int(seed))
        if cell not in cells:
            continue
        recipe = study.recipe(cell)
        run_id = str(run.run_id.iloc[0]) if "run_id" in run else None
        entry = entry_for(
            study,
            cell,
            recipe,
            run_id=run_id,
            source=f"imported from {Path(path).as_posix()} at commit {commit_of()[:12]} (trained "
            "before ledgers existed)"
            + "".join(f"; label {old} then" for old, new in rename.items() if new == label),
        )
        history = run[["episode", *[m for m in ALL_METRICS if m in run]]]
        added += ledger.add(entry, history)
    return added, len(cells) - len(ledger.entries())
