"""`serlfd ablate`: the paper's ablation grid (variants x seeds) as tracked runs, in parallel.

Each (variant, seed) is one MLflow run nested under one parent run of the grid. The grid is
idempotent: a run already FINISHED with the same resolved recipe is skipped, an unfinished one
with a checkpoint on this machine is resumed, anything else starts fresh. Jobs run in a process
pool (one per core by default, torch threads split so workers x threads = cores) or as Ray tasks.
"""

from __future__ import annotations

import contextlib
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid import signals as grid_signals
from serlfd_cli.grid.signals import GridInterrupted
from serlfd_cli.recipes import Recipe, load_recipe, recipe_path
from serlfd_cli.seeding import check_seed
from serlfd_cli.system import numerics
from serlfd_cli.variants import PAPER_VARIANTS, VARIANTS, for_variant, get_variant

ABLATION_TAG = "serlfd.ablation"  # on the parent run: the digest of the grid's recipe
EXECUTORS = ("process", "ray")


@dataclass(frozen=True)
class Job:
    """One cell of the grid, as plain data so it pickles to a worker process or a Ray task."""

    recipe: dict[str, Any]
    variant: str
    seed: int
    profile: str
    results: str
    tracking_uri: str | None
    parent_run_id: str | None
    resume: str | None  # a run folder to continue, or None for a fresh run
    device: str
    threads: int
    label: str | None = None
    progress_path: str | None = (
        None  # where the run reports its progress (serlfd_cli.grid.progress)
    )


def run_job(job: Job, stopped_before: bool = False) -> dict[str, Any]:
    """Worker entry point: one seed's training, quiet, its summary returned. An interrupt (the
    driver's SIGTERM in a pool worker, ``ray.cancel`` in a Ray task) stops the run at its last
    checkpoint (MLflow status KILLED) and returns ``{"interrupted": True}``; a worker told to
    stop (or started after the grid's stop, ``stopped_before``) starts no further job."""
    from serlfd_cli.grid.progress import worker_output
    from serlfd_cli.grid.runner import RunOptions, run_training

    if stopped_before or grid_signals.worker.stopping:
        return {"variant": job.variant, "seed": job.seed, "interrupted": True, "started": False}
    recipe = Recipe.model_validate(job.recipe)
    grid_signals.worker.active = True
    try:
        with worker_output(job.progress_path):  # pybullet's and MLflow's chatter: the run's log
            options = RunOptions(
                device=job.device,
                threads=job.threads,
                tracking_uri=job.tracking_uri,
                resume=job.resume,
                parent_run_id=job.parent_run_id,
                quiet=True,
                label=job.label,
                progress_path=job.progress_path,
            )
            summary = run_training(
                None if job.resume else recipe,
                None if job.resume else get_variant(job.variant),
                job.seed,
                job.profile,
                Path(job.results),
                options,
            )
    except KeyboardInterrupt:
        return {"variant": job.variant, "seed": job.seed, "interrupted": True, "started": True}
    finally:
        grid_signals.worker.active = False
    return {"variant": job.variant, "seed": job.seed, **summary}


def parse_variants(text: str) -> list[str]:
    names = {"all": list(VARIANTS), "paper": list(PAPER_VARIANTS)}.get(
        text.strip(), [v.strip() for v in text.split(",") if v.strip()]
    )
    for name in names:
        get_variant(name, "--variants")
    if not names:
        raise SerlfdError("no variants given", field="--variants")
    return names


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise SerlfdError(
            f"seeds must be integers separated by commas, got {text!r}", field="--seeds"
        ) from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise SerlfdError(f"give distinct seeds, got {text!r}", field="--seeds")
    for seed in seeds:
        check_seed(seed, field="--seeds")
    return seeds


def plan(
    recipe: Recipe,
    variants: list[str],
    seeds: list[int],
    profile: str,
    results: Path,
    tracking_uri: str | None,
    workers: int,
    device: str,
    label: str | None = None,
    threads: int | None = None,
) -> tuple[list[Job], list[tuple[str, int, str]], str]:
    """Find the parent run and decide, per cell, skip / resume / fresh. Returns (jobs, skipped, parent)."""
    from serlfd_cli.grid.checkpoints import CHECKPOINT, PREVIOUS_CHECKPOINT
    from serlfd_cli.tracking import RECIPE_DIGEST_TAG, RUN_DIR_TAG
    from serlfd_cli.tracking.mlflow import MlflowTracker, experiment_name, find_run, with_retry

    tracker = MlflowTracker(results=results, tracking_uri=tracking_uri)
    digest = recipe.digest()
    parent_name = f"ablation {profile} {digest[:8]}" + (f" {label}" if label else "")
    experiment = experiment_name(recipe.domain, recipe.agent)
    exp_id = tracker.experiment_id(recipe.domain, recipe.agent)
    parents = with_retry(
        tracker.client.search_runs,
        [exp_id],
        filter_string=f"tags.`{ABLATION_TAG}` = '{digest}'",
        max_results=1,
    )
    if parents:
        parent_id = parents[0].info.run_id
    else:
        parent_id = tracker.start_parent(recipe.domain, recipe.agent, profile, parent_name)
        tracker.set_tags({ABLATION_TAG: digest, RECIPE_DIGEST_TAG: digest}, run_id=parent_id)

    threads = threads or max(1, (os.cpu_count() or 1) // workers)
    jobs, skipped = [], []
    for variant in variants:
        run_label = label_for(label, variant)
        run_recipe = for_variant(recipe, get_variant(variant), run_label)
        run_digest = run_recipe.digest()
        for seed in seeds:
            run = find_run(
                tracker.client,
                experiment,
                recipe.domain,
                recipe.agent,
                variant,
                seed,
                profile,
                label=run_label,
            )
            resume = None
            if run is not None and run.data.tags.get(RECIPE_DIGEST_TAG) == run_digest:
                if run.info.status == "FINISHED":
                    skipped.append((variant, seed, run.info.run_id))
                    continue
                folder = run.data.tags.get(RUN_DIR_TAG)
                if folder and any(
                    (Path(folder) / name).exists() for name in (CHECKPOINT, PREVIOUS_CHECKPOINT)
                ):
                    resume = folder
                elif folder and not run.data.metrics:
                    # Killed before its first checkpoint (so before its first episode): an empty
                    # run. It is deleted, so the fresh run of the cell is its only run, but only
                    # when it is provably this user's and dead: its folder is here, its spool was
                    # sealed for it by this user's serlfd, and no process holds the folder's lock
                    # (a run still setting up, or trained on another machine, is left alone).
                    from serlfd_cli.tracking.spool import abandoned

                    with abandoned(folder, run.info.run_id) as dead:
                        if dead:
                            with_retry(tracker.client.delete_run, run.info.run_id)
            jobs.append(
                Job(
                    run_recipe.model_dump(mode="json"),
                    variant,
                    seed,
                    profile,
                    str(results),
                    tracking_uri,
                    parent_id,
                    resume,
                    device,
                    threads,
                    run_label,
                )
            )
    return jobs, skipped, parent_id


def label_for(label: str | None, variant: str) -> str:
    """A run's label from ``--label``: the variant's name when none, ``{variant}`` filled in."""
    return variant if not label else label.replace("{variant}", variant)


class _Tally:
    """What a grid's jobs came to so far: the summaries and failures of those that ended, and
    which finished or were stopped (what ``GridInterrupted`` reports)."""

    def __init__(self, jobs: list[Job], on_done, command: str | None):
        self.jobs, self.on_done, self.command = jobs, on_done, command
        self.summaries: list[dict[str, Any]] = []
        self.failures: list[str] = []
        self.finished: list[Job] = []
        self.stopped: list[Job] = []

    def done(self, job: Job, result: dict[str, Any] | None, error: BaseException | None) -> None:
        if result is not None and result.get("interrupted"):
            if result.get("started"):
                self.stopped.append(job)
            return
        if error is not None:
            self.failures.append(f"{job.variant} seed {job.seed}: {error}")
        else:
            self.summaries.append(result)
            self.finished.append(job)
        if self.on_done is not None:
            self.on_done(job, result, error)

    def interrupted(self, signame: str, started_unknown: list[Job] = ()) -> GridInterrupted:
        seen = {id(j) for j in (*self.finished, *self.stopped)} | {id(j) for j in started_unknown}
        not_started = [j for j in self.jobs if id(j) not in seen]
        return GridInterrupted(
            signame,
            self.stopped + list(started_unknown),
            self.finished,
            not_started,
            self.failures,
            self.command,
        )


def execute(
    jobs: list[Job],
    workers: int,
    executor: str,
    ray_address: str | None,
    on_done=None,
    command: str | None = None,
) -> list[dict[str, Any]]:
    """Run the jobs in a process pool or as Ray tasks; failures are collected, never hidden.

    The first SIGINT or SIGTERM stops the grid: pending jobs are cancelled, every running one
    is stopped at its last checkpoint (pool workers get SIGTERM, Ray tasks ``ray.cancel``),
    and :class:`GridInterrupted` says what ran, what finished and ``command`` to resume. A
    second signal kills the workers and exits at once (130)."""
    if not jobs:
        return []
    tally = _Tally(jobs, on_done, command)
    if executor == "process":
        _in_pool(jobs, workers, tally)
    elif executor == "ray":
        _on_ray(jobs, ray_address, tally)
    else:
        raise SerlfdError(f"unknown executor {executor!r}; use process or ray", field="--executor")
    if tally.failures:
        failed = " | ".join(tally.failures)
        raise SerlfdError(f"{len(tally.failures)} of {len(jobs)} runs failed: {failed}")
    return tally.summaries


def _say_stopping(signame: str) -> None:
    grid_signals.say(
        f"stopping the grid ({signame}): every running run ends at its last "
        "checkpoint (Ctrl-C again to exit at once)"
    )


def _in_pool(jobs: list[Job], workers: int, tally: _Tally) -> None:
    """The jobs in a local pool of spawned processes, until they end or a signal stops them."""
    import multiprocessing

    with grid_signals.Signals() as signals:
        pool = None
        futures: dict = {}
        handled: set = set()
        try:
            # spawn: a clean interpreter per worker (pybullet and torch do not like fork).
            with signals.blocked():
                pool = ProcessPoolExecutor(
                    max_workers=workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=grid_signals.worker_init,
                    initargs=(os.getpid(),),
                )
                futures = {pool.submit(run_job, job): job for job in jobs}
            for future in as_completed(futures):
                error = future.exception()
                handled.add(future)
                tally.done(futures[future], None if error else future.result(), error)
            pool.shutdown(wait=True)
        except grid_signals.Stop as stop:
            _stop_pool(stop.signame, pool, futures, handled, signals, tally)


def _stop_pool(signame: str, pool, futures: dict, handled: set, signals, tally: _Tally) -> None:
    """A pool's stop: SIGTERM to every worker (each run ends at its checkpoint), a grace period,
    then ``GridInterrupted``; a second signal kills the workers."""
    import signal
    from concurrent.futures import CancelledError, wait

    _say_stopping(signame)
    processes = dict(pool._processes or {}) if pool is not None else {}

    def kill_now() -> None:
        for pid in processes:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        running = [futures[f] for f in futures if not f.done()]
        grid_signals.say(
            "interrupted again: workers killed; " + tally.interrupted(signame, running).line()
        )
        grid_signals.exit_now(130)

    signals.on_second = kill_now
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)
    for pid in processes:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGTERM)
    left = [f for f in futures if not f.done()]
    wait(left, timeout=grid_signals.STOP_GRACE_S)
    for future, job in futures.items():
        if not future.done() or future.cancelled() or future in handled:
            continue  # (a run that ended before the stop was counted then)
        with contextlib.suppress(CancelledError):
            error = future.exception()
            tally.done(job, None if error else future.result(), error)
    unknown = [futures[f] for f in futures if not f.done()]
    for proc in processes.values():
        proc.join(timeout=2.0)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=2.0)
    raise tally.interrupted(signame, unknown) from None


def _on_ray(jobs: list[Job], ray_address: str | None, tally: _Tally) -> None:
    """The jobs as Ray tasks (a local Ray, or the cluster at ``ray_address``)."""
    import ray

    started_here = False
    refs: dict = {}
    pending: list = []
    stop_path = None
    with grid_signals.Signals(deferred=True) as signals:
        try:
            if not ray.is_initialized():
                started_here = True
                if ray_address:
                    ray.init(address=ray_address, log_to_driver=False)
                else:
                    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
                signals.install()  # ray.init puts its own SIGTERM handler (it aborts) in place
            signals.check()
            stop_path = grid_signals.stop_file(jobs[0].progress_path)
            if stop_path is not None:
                stop_path.unlink(missing_ok=True)  # left by an earlier stop of this grid
            # a cluster's workers did not inherit this process's environment: the mode goes
            # with each task, and the package's import applies it before numpy and torch load
            numerics_env = {"env_vars": {numerics.MODE_ENV: numerics.mode()}}
            task = ray.remote(num_cpus=jobs[0].threads, max_retries=0, runtime_env=numerics_env)(
                grid_signals.ray_task
            )
            refs = {task.remote(run_job, job, stop_path): job for job in jobs}
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                signals.check()
                for ref in ready:
                    try:
                        tally.done(refs[ref], ray.get(ref), None)
                    except Exception as exc:  # noqa: BLE001 - reported per job below
                        tally.done(refs[ref], None, exc)
        except grid_signals.Stop as stop:
            pending = [r for r in refs if r in set(pending)]
            _stop_ray(stop.signame, refs, pending, stop_path, signals, tally)
        finally:
            if started_here and ray.is_initialized():
                with contextlib.suppress(Exception):
                    ray.shutdown()


def _stop_ray(signame: str, refs: dict, pending: list, stop_path, signals, tally: _Tally) -> None:
    """Ray's stop: each task ends at its last checkpoint (on the stop file where it sees the
    driver's folder, else on Ray's cancel); a second signal force-cancels them."""
    import ray

    stopped_at = int(time.time() * 1000) - 1000
    _say_stopping(signame)

    def kill_now() -> None:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        grid_signals.say(
            "interrupted again: tasks killed; "
            + tally.interrupted(signame, [refs[r] for r in pending]).line()
        )
        grid_signals.exit_now(130)

    signals.on_second = kill_now
    if stop_path is not None:
        stop_path.touch()
    for ref in pending:
        with contextlib.suppress(Exception):
            ray.cancel(ref)
    ready, unknown = (
        ray.wait(pending, num_returns=len(pending), timeout=grid_signals.STOP_GRACE_S)
        if pending
        else ([], [])
    )
    cancelled = []
    for ref in ready:
        try:
            tally.done(refs[ref], ray.get(ref), None)
        except Exception:  # noqa: BLE001 - cancelled: running or queued
            cancelled.append(refs[ref])
    for ref in unknown:
        with contextlib.suppress(Exception):
            ray.cancel(ref, force=True)
    # A cancelled task that had started ends KILLED in the store: look it up there.
    raise tally.interrupted(
        signame, _started(cancelled, stopped_at) + [refs[r] for r in unknown]
    ) from None


def _started(jobs: list[Job], since_ms: int) -> list[Job]:
    """Those of ``jobs`` (cancelled Ray tasks: ``ray.get`` does not say whether they had begun)
    whose run the store has ended since ``since_ms``: they were running when the grid stopped."""
    if not jobs:
        return []
    from serlfd_cli.tracking.mlflow import (
        experiment_name,
        find_run,
        open_client,
        resolve_tracking_uri,
    )

    try:
        client = open_client(resolve_tracking_uri(jobs[0].results, jobs[0].tracking_uri))
        recipe = Recipe.model_validate(jobs[0].recipe)
        out = []
        for job in jobs:
            run = find_run(
                client,
                experiment_name(recipe.domain, recipe.agent),
                recipe.domain,
                recipe.agent,
                job.variant,
                job.seed,
                job.profile,
                label=job.label,
            )
            if run is not None and (run.info.end_time or 0) >= since_ms:
                out.append(job)
        return out
    except Exception:  # noqa: BLE001 - the line then counts them as not started
        return []


def ablate(
    domain: str,
    agent: str,
    variants: str = "all",
    seeds: str = "777,92,450",
    profile: str = "quick",
    results: Path = Path("results"),
    workers: int | None = None,
    executor: str = "process",
    ray_address: str | None = None,
    tracking_uri: str | None = None,
    overrides: tuple[str, ...] = (),
    device: str = "cpu",
    on_done=None,
    label: str | None = None,
    threads: int | None = None,
    command: str | None = None,
    progress=None,
) -> dict[str, Any]:
    """Plan and run the grid; returns {"parent_run_id", "skipped", "ran"}. ``command``: the
    command that resumes it, named when a signal stops it (:class:`GridInterrupted`).

    ``progress``: a ``serlfd_cli.grid.progress.GridProgress`` to show the grid live (or None).

    ``label`` names the configuration the runs are grouped under (see ``LABEL_TAG``); with
    several variants it must contain ``{variant}``, e.g. ``{variant}-stepcost``."""
    from serlfd_cli.grid.checkpoints import check_writable
    from serlfd_cli.grid.runner import check_label, removed_if_refused, resolve_device

    # Every argument is checked before anything is written: no store, no parent run, no run folder.
    recipe = load_recipe(recipe_path(domain, agent), profile=profile, overrides=overrides)
    if workers is not None and workers < 1:
        raise SerlfdError(f"must be at least 1, got {workers}", field="--workers")
    workers = workers or os.cpu_count() or 1
    if executor not in EXECUTORS:
        raise SerlfdError(f"unknown executor {executor!r}; use process or ray", field="--executor")
    names, seed_list = parse_variants(variants), parse_seeds(seeds)
    check_label(label, template=True)
    if label and len(names) > 1 and "{variant}" not in label:
        raise SerlfdError(
            f"one label {label!r} for {len(names)} variants; put {{variant}} in it", field="--label"
        )
    resolve_device(device)
    from serlfd_cli.tracking import mask_secrets
    from serlfd_cli.tracking.mlflow import probe_store, resolve_tracking_uri

    probe_store(resolve_tracking_uri(results, tracking_uri))  # before anything is written
    with removed_if_refused(Path(results)):
        check_writable(Path(results))
        jobs, skipped, parent = plan(
            recipe,
            names,
            seed_list,
            profile,
            Path(results),
            tracking_uri,
            workers,
            device,
            label,
            threads,
        )
    if progress is not None:  # each job reports to a file that the display reads
        jobs, on_done = progress.begin(
            jobs,
            skipped,
            results=Path(results),
            parent_run_id=parent,
            workers=workers,
            on_done=on_done,
            tracking_uri=tracking_uri,
        )
    try:
        ran = execute(
            jobs,
            min(workers, max(1, len(jobs))),
            executor,
            ray_address,
            on_done=on_done,
            # the command to resume with, shown when a signal stops the grid: no password in it
            command=None if command is None else mask_secrets(command),
        )
    finally:
        if progress is not None:
            progress.end()
    from serlfd_cli.tracking.mlflow import MlflowTracker, reason

    try:
        tracker = MlflowTracker(results=results, tracking_uri=tracking_uri)
        tracker.set_terminated("FINISHED", run_id=parent)
    except Exception as exc:  # noqa: BLE001 - the runs are done; only the parent's end is missing
        grid_signals.say(
            f"tracking: could not end the grid's parent run {parent} ({reason(exc)}); it stays "
            "RUNNING until the same ablate command runs again"
        )
    return {
        "parent_run_id": parent,
        "skipped": skipped,
        "ran": ran,
        "jobs": [asdict(j) | {"recipe": None} for j in jobs],
    }
