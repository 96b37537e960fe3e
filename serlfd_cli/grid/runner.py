"""Runs one training from the command line: device and threads, tracking, resume, the progress bar."""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import signal
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from rich.console import Console
from rich.progress import Progress

from serlfd_cli.algorithm.precision import check_bf16
from serlfd_cli.errors import SerlfdError
from serlfd_cli.explain.rewards import agent_reward
from serlfd_cli.recipes import Recipe
from serlfd_cli.seeding import check_seed
from serlfd_cli.system import numerics
from serlfd_cli.system.files import refuse_link
from serlfd_cli.variants import Variant, check_label, for_variant, get_variant

os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (what a scheduler sends) stops training as Ctrl-C does: the run ends KILLED with
    its last checkpoint, the tracker's spool keeps what is unsent. Later SIGTERMs are ignored so
    that the clean-up is not cut short (SIGKILL still ends it). Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hits = []

    def handler(signum, frame):
        hits.append(signum)
        if len(hits) == 1:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def resolve_device(device: str) -> str:
    if device != "cpu" and not device.startswith("cuda"):
        raise SerlfdError(f"unknown device {device!r}; use cpu, cuda or cuda:N", field="--device")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise SerlfdError(
            f"device {device!r} requested but CUDA is not available here", field="--device"
        )
    return device


def new_run_dir(
    results: Path,
    recipe: Recipe,
    variant: Variant,
    seed: int,
    profile: str,
    label: str | None = None,
) -> Path:
    check_label(label)
    group = label or variant.name
    name = f"{recipe.domain}_{recipe.agent}_{group}_{profile}_seed{seed}-{uuid.uuid4().hex[:8]}"
    return Path(results) / "runs" / name


def resolve_resume(ref: str, results: Path, tracker) -> Path:
    """``--resume RUN``: a run folder, or a tracked run (id, id prefix or name) whose folder is tagged."""
    from serlfd_cli.tracking import RUN_DIR_TAG

    if Path(ref).is_dir():
        return Path(ref)
    if tracker is None:
        raise SerlfdError(
            f"no run folder {ref!r} (without tracking, --resume takes a folder)", field="--resume"
        )
    from serlfd_cli.tracking.lookup import find_tracked_run

    run = find_tracked_run(tracker.client, ref)
    folder = run.data.tags.get(RUN_DIR_TAG)
    if not folder or not Path(folder).is_dir():
        raise SerlfdError(
            f"run {run.info.run_id} has no run folder on this machine ({folder})", field="--resume"
        )
    return Path(folder)


def _count(n: int, what: str) -> str:
    """``1 episode``, ``2 episodes``."""
    return f"{n} {what}{'' if n == 1 else 's'}"


def _finished(tracker, info: dict) -> bool:
    """Whether a run folder's tracked run has already ended as FINISHED (untracked: unknown)."""
    if tracker is None or not info.get("run_id"):
        return False
    from serlfd_cli.tracking.mlflow import with_retry

    try:
        run = with_retry(tracker.client.get_run, info["run_id"])
    except Exception:  # noqa: BLE001  (a run the store no longer has: resume says it)
        return False
    return run.info.status == "FINISHED"


def demos_line(domain: str, folder: str | Path | None) -> str:
    """Which demonstrations a run learns from: ``demonstrations: <folder>, N episodes (K
    successful)``."""
    from serlfd_cli.demos.format import demo_folder, load_demos

    path, _ = demo_folder(folder if folder is not None else domain)
    trajectories = load_demos(path, expected_domain=domain)
    wins = sum(t.success for t in trajectories)
    n = len(trajectories)
    return f"demonstrations: {path}, {n} episode{'s' if n != 1 else ''} ({wins} successful)"


def read_run_info(run_dir: Path) -> tuple[Recipe, dict]:
    """The recipe and the ``run.json`` record of a run folder; SerlfdError when it is not one."""
    from serlfd_cli.grid.checkpoints import RUN_INFO

    refuse_link(run_dir / RUN_INFO)
    try:
        info = json.loads((run_dir / RUN_INFO).read_text())
        recipe = Recipe.model_validate(info["recipe"])
        check_seed(info["seed"], field="seed")
        get_variant(info["variant"])
        str(info["profile"])
    except (OSError, ValueError, KeyError, TypeError, SerlfdError) as exc:
        raise SerlfdError(
            f"not a resumable run folder ({type(exc).__name__})", path=run_dir / RUN_INFO
        ) from None
    return recipe, info


def check_resume_target(ref: str, results: Path, tracking_uri: str | None, track: bool) -> None:
    """Refuse a ``--resume`` that cannot work before any tracking store is created."""
    if Path(ref).is_dir():
        read_run_info(Path(ref))
        return
    if not track:
        return  # resolve_resume says it: without tracking, --resume takes a folder
    from serlfd_cli.tracking.mlflow import resolve_tracking_uri, sqlite_path

    db = sqlite_path(resolve_tracking_uri(results, tracking_uri))
    if db is not None and not db.exists():
        raise SerlfdError(
            f"no run folder {ref!r} and no tracking store to look it up in ({db} does not exist)",
            field="--resume",
        )


def make_tracker(results: Path, tracking_uri: str | None, track: bool):
    if not track:
        return None
    from serlfd_cli.tracking.mlflow import TRAIN_HINT, MlflowTracker

    return MlflowTracker(results=results, tracking_uri=tracking_uri, hint=TRAIN_HINT)


@contextlib.contextmanager
def removed_if_refused(results: Path) -> Iterator[None]:
    """A results folder this command creates is removed again when the command is refused
    before it wrote anything there (a tracking store it cannot open): it stays only empty."""
    existed = results.exists()
    try:
        yield
    except SerlfdError:
        if not existed:
            with contextlib.suppress(OSError):
                results.rmdir()  # only when empty
        raise


def _banner(recipe: Recipe, variant: Variant, seed: int, profile: str, resumed: bool) -> str:
    return (
        f"[bold]{recipe.domain}[/] [bold]{variant.label_for(recipe.agent)}[/], seed {seed}, "
        f"profile {profile}: {recipe.train.episodes} episodes{' (resumed)' if resumed else ''}, "
        f"{numerics.mode()} numerics"
    )


@dataclass(frozen=True)
class RunOptions:
    """How one run is trained, tracked and shown: ``serlfd train``'s options, a grid job's."""

    device: str = "cpu"  # torch device: cpu, cuda or cuda:N
    threads: int | None = None  # torch CPU threads (None: torch's choice)
    tracking_uri: str | None = None  # MLflow (None: $MLFLOW_TRACKING_URI, else the results')
    track: bool = True  # log to MLflow (False: only checkpoints and recordings)
    resume: str | None = None  # continue this run (its id, prefix, name or folder)
    parent_run_id: str | None = None  # the grid's parent run
    quiet: bool = False  # no bar and no lines (a grid worker's)
    label: str | None = None  # the group the run is compared in (default: the variant's name)
    demos: str | Path | None = (
        None  # demonstrations (default demos/<domain>; a resume keeps its own)
    )
    progress_path: str | Path | None = None  # where a grid's parent reads this run's progress


@dataclass
class _OpenRun:
    """A run ready to train: what it is, its folder and its tracker."""

    recipe: Recipe
    variant: Variant
    seed: int
    profile: str
    run_dir: Path
    demos: str | Path | None
    tracker: Any


def run_training(
    recipe: Recipe | None,
    variant: Variant | None,
    seed: int,
    profile: str,
    results: Path,
    options: RunOptions = RunOptions(),
) -> dict[str, float]:
    """Train one seed (or ``options.resume`` one); prints a live progress bar and a summary.
    Every argument is checked before anything is written (no results folder, store or run
    folder)."""
    device = resolve_device(options.device)
    if options.threads is not None and options.threads < 1:
        raise SerlfdError(f"must be at least 1, got {options.threads}", field="--threads")
    check_label(options.label)
    if options.resume is None:
        recipe = _checked_new_run(recipe, variant, seed, device, options.label)
    numerics.check()
    console = Console(stderr=True, quiet=options.quiet)
    # On a terminal a transient line says what the first seconds go to; it is erased before
    # anything else prints, so that an error stays one line.
    starting = (
        console.status("starting: the tracking store, torch and the simulation load")
        if console.is_terminal and not options.quiet
        else contextlib.nullcontext()
    )
    with starting:
        run = _open_run(recipe, variant, seed, profile, Path(results), options)
    if isinstance(run, dict):  # a finished run: nothing to resume
        return run
    return _train_with_bar(run, device, options, console)


def _checked_new_run(recipe: Recipe, variant: Variant, seed: int, device: str, label) -> Recipe:
    """A new run's seed, variant and precision checked; its recipe as the variant runs it."""
    check_seed(seed)
    agent_reward(variant.reward, recipe.shaping)  # a variant's unknown reward kind: one line
    recipe = for_variant(recipe, variant, label)
    check_bf16(recipe.train.precision, device)
    if torch.device(device).type == "cpu":  # bf16 on the CPU needs native numerics
        numerics.check(recipe.train.precision)
    return recipe


def _open_run(recipe, variant, seed: int, profile: str, results: Path, options: RunOptions):
    """The store probed, the tracker made and the run's folder: a new one, or the resumed
    run's (a dict instead when that run is finished)."""
    from serlfd_cli.grid.checkpoints import check_writable

    # Subnormal Adam moments slow CPU arithmetic badly after a few thousand updates (results/BENCH.md).
    torch.set_flush_denormal(True)
    if options.threads:
        torch.set_num_threads(options.threads)
    uri, track = options.tracking_uri, options.track
    if track:  # a server that does not answer is one line now, before anything is written
        from serlfd_cli.tracking.mlflow import TRAIN_HINT, probe_store, resolve_tracking_uri

        probe_store(resolve_tracking_uri(results, uri), TRAIN_HINT)
    with removed_if_refused(results):
        check_writable(results)
        if options.resume is not None:
            check_resume_target(options.resume, results, uri, track)
        tracker = make_tracker(results, uri, track)
    if options.resume is None:
        run_dir = new_run_dir(results, recipe, variant, seed, profile, options.label)
        return _OpenRun(recipe, variant, seed, profile, run_dir, options.demos, tracker)
    return _resumed_run(options.resume, results, tracker, options.quiet)


def _resumed_run(resume: str, results: Path, tracker, quiet: bool):
    """The run ``resume`` names, as its folder holds it; a dict when it is finished."""
    from serlfd_cli.grid.checkpoints import (
        CHECKPOINT,
        PREVIOUS_CHECKPOINT,
        load_checkpoint,
        refuse_unsafe_checkpoint,
    )

    run_dir = resolve_resume(resume, results, tracker)
    recipe, info = read_run_info(run_dir)
    if not any((run_dir / name).exists() for name in (CHECKPOINT, PREVIOUS_CHECKPOINT)):
        load_checkpoint(run_dir)  # killed before its first checkpoint: the one-line refusal, now
    refuse_unsafe_checkpoint(run_dir)  # a crafted file: one line, before anything is shown
    if _finished(tracker, info):
        Console(stderr=True, quiet=quiet).print(
            f"{run_dir}: the run is finished ({recipe.train.episodes} episodes): nothing to resume",
            highlight=False,
            soft_wrap=True,
        )
        return {"run_dir": str(run_dir), "episodes": recipe.train.episodes, "finished": True}
    variant, seed = get_variant(info["variant"]), int(info["seed"])
    return _OpenRun(recipe, variant, seed, info["profile"], run_dir, info.get("demos"), tracker)


def _train_with_bar(run: _OpenRun, device: str, options: RunOptions, console) -> dict:
    """Algorithm 1 for the run, under its live bar (or a grid's progress file)."""
    from serlfd_cli.grid.checkpoints import CHECKPOINT, PREVIOUS_CHECKPOINT
    from serlfd_cli.grid.progress import (
        ProgressFile,
        failure_reported,
        train_bar_columns,
        write_interval,
    )
    from serlfd_cli.grid.train import train

    recipe, run_dir, resumed = run.recipe, run.run_dir, options.resume is not None
    console.print(_banner(recipe, run.variant, run.seed, run.profile, resumed), highlight=False)
    console.print(f"run folder {run_dir}", highlight=False, soft_wrap=True)
    console.print(demos_line(recipe.domain, run.demos), highlight=False, soft_wrap=True)
    columns = train_bar_columns(console.width, recipe.train.episodes)
    t0 = time.perf_counter()
    episodes = recipe.train.episodes
    path = options.progress_path
    reporter = None if path is None else ProgressFile(path, episodes, interval=write_interval())
    with (
        Progress(
            *columns, console=console, transient=False, disable=options.quiet, expand=True
        ) as bar,
        failure_reported(reporter),
    ):
        task = bar.add_task("train", total=episodes, score=0.0, success=0.0, sps=0.0)

        def progress(episode: int, metrics: dict[str, float]) -> None:
            bar.update(
                task,
                completed=episode,
                score=round(metrics["score_100"], 2) + 0.0,  # never "-0.00"
                success=metrics["success_rate_100"],
                sps=metrics["steps_per_second"],
            )
            if reporter is not None:
                reporter.episode(episode, metrics)

        try:
            summary = train(
                recipe,
                run.variant,
                run.seed,
                run_dir,
                profile=run.profile,
                device=device,
                tracker=run.tracker,
                parent_run_id=options.parent_run_id,
                resume=resumed,
                progress=progress,
                label=options.label,
                demos=options.demos,
            )
        except KeyboardInterrupt:
            if (run_dir / CHECKPOINT).exists() or (run_dir / PREVIOUS_CHECKPOINT).exists():
                console.print(
                    f"stopped: {run_dir} keeps its last checkpoint; resume with: "
                    f"serlfd train --resume {shlex.quote(str(run_dir))}"
                )
            raise
    if reporter is not None:
        reporter.finish(summary)
    where = f"MLflow {run.tracker.shown_uri}" if run.tracker is not None else "not tracked"
    console.print(
        f"done: {_count(summary['episodes'], 'episode')}, {_count(summary['env_steps'], 'env step')} "
        f"in {time.perf_counter() - t0:.0f} s; final 100-episode score "
        f"{round(summary['score_100'], 2) + 0.0:.2f}, success rate {summary['success_rate_100']:.1%}; "
        f"{where}; run folder {run_dir}"
    )
    return summary
