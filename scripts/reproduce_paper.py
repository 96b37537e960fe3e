"""`make reproduce-paper`: every panel's ablation, then every figure and the table, into results/.

PROFILE=quick (default): the smallest grid that tests claim 1 on a 2-core machine: Robot-Push-Simple,
TD3fD against TD3fD+SE, seeds 777, 92, 450, 1,000 episodes at the paper's 2 updates per step.
PROFILE=paper: the paper's budget for every panel (TD3 on the three robot domains, SAC on
Push-Simple and Push, SQL on Pacman), all five variants, 3 seeds; its estimated time on this
machine is printed first.
Rerunning is cheap: finished runs are skipped, unfinished ones resumed.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from serlfd_cli.ablate import ablate
from serlfd_cli.estimate import estimate_grid
from serlfd_cli.plots.cli import curves_command, explain_command, recorded_episodes, table_command
from serlfd_cli.progress import PROGRESS_DIR, GridProgress, output_to
from serlfd_cli.tracking.mlflow import MlflowTracker
from serlfd_cli.variants import VARIANTS

PANELS = {
    "smoke": [("robot-push-simple", "td3"), ("robot-push", "td3")],
    "quick": [("robot-push-simple", "td3")],
    "paper": [
        ("robot-push-simple", "td3"),
        ("robot-push", "td3"),
        ("robot-remove-and-push", "td3"),
        ("robot-push-simple", "sac"),
        ("robot-push", "sac"),
        ("pacman", "sql"),
    ],
}
SEEDS = {"smoke": "777,92", "quick": "777,92,450", "paper": "777,92,450"}
VARIANT_SETS = {"smoke": list(VARIANTS), "quick": ["rlfd", "se"], "paper": list(VARIANTS)}


def best_explained_run(
    results: Path, domain: str, agent: str, profile: str
) -> tuple[str, int, bool] | None:
    """The +SE run (label ``se``) with the best final score that has an explanation record:
    (run id, episode, swapped). Its closing episode in the colour layout the demonstrations
    never show comes first; else its last recorded training episode."""
    from serlfd_cli.runs import runs_table

    tracker = MlflowTracker(results=results)
    table = runs_table(tracker.tracking_uri)
    rows = table[
        (table.domain == domain)
        & (table.agent == agent)
        & (table.label == "se")
        & (table.profile == profile)
        & (table.status == "FINISHED")
    ]
    for _, row in rows.sort_values("score_100", ascending=False).iterrows():
        for swapped in (True, False):
            episodes = recorded_episodes(tracker.client, row.run_id, swapped=swapped)
            if episodes:
                return row.run_id, episodes[-1], swapped
    return None


def claim1_verdict(results: Path) -> list[str]:
    """What the quick profile is for, what it was expected to show and what it showed."""
    from serlfd_cli.plots.cli import _histories, _store
    from serlfd_cli.plots.table import bootstrap_difference_ci, final_scores

    df = _histories(_store(results, None), "quick")
    df = df[(df.domain == "robot-push-simple") & (df.agent == "td3")]
    finals, rates = {}, {}
    for label in ("rlfd", "se"):
        group = df[df.variant == label]
        if group.empty:
            return []
        episode, by_run = final_scores(group)
        seed_of = group.groupby("run_id").seed.first()
        finals[label] = {int(seed_of[run]): float(v) for run, v in by_run.items()}
        at = group[group.episode == episode]
        rates[label] = (at.success_rate_100.mean(), at.one_object_rate_100.mean())
    d, low, high = bootstrap_difference_ci(
        np.array(list(finals["se"].values())), np.array(list(finals["rlfd"].values()))
    )

    def seeds(label: str) -> str:
        return ", ".join(f"{seed}: {v:.1f}" for seed, v in sorted(finals[label].items()))

    mean = {k: float(np.mean(list(v.values()))) for k, v in finals.items()}
    return [
        "## Claim 1 on this machine",
        "",
        "Expected (the paper's Fig. 3, Push-Simple): TD3fD+SE well above TD3fD by episode ~600.",
        "",
        f"Showed, final 100-episode score at episode {episode}: TD3fD {mean['rlfd']:.1f} "
        f"(seed {seeds('rlfd')}), TD3fD+SE {mean['se']:.1f} (seed {seeds('se')}); difference "
        f"{d:+.1f}, 95% bootstrap CI [{low:.1f}, {high:.1f}]: "
        + (
            "SE is ahead on these seeds."
            if low > 0
            else "the interval holds 0, so three seeds do not show it."
        )
        + f" Success rate {rates['rlfd'][0]:.0%} and {rates['se'][0]:.0%}; an object in its"
        f" region at the end of {rates['rlfd'][1]:.0%} and {rates['se'][1]:.0%} of the last 100"
        " episodes. Why, with the explainer search and the controls:"
        " [`claim1/README.md`](claim1/README.md).",
        "",
        "Claim 3 for SAC (SACfD against SACfD+SE, with the discriminator's q(a|s) fixed at the"
        " bounds and as the paper wrote it): [`claim3-sac/README.md`](claim3-sac/README.md).",
        "",
    ]


def run_times(results: Path, profile: str, panels, variants) -> str:
    """The grid's runs as the store has them: how long each took, first start to last end."""
    from serlfd_cli.runs import runs_table

    table = runs_table(MlflowTracker(results=results).tracking_uri)
    keep = table[
        table.profile.eq(profile)
        & table.label.isin(variants)
        & table.status.eq("FINISHED")
        & table.apply(lambda r: (r.domain, r.agent) in set(panels), axis=1)
    ]
    if keep.empty:
        return "no finished runs"
    client = MlflowTracker(results=results).client
    spans = [client.get_run(run_id).info for run_id in keep.run_id]
    minutes = [(i.end_time - i.start_time) / 60_000 for i in spans]
    span = (max(i.end_time for i in spans) - min(i.start_time for i in spans)) / 60_000
    return (
        f"{len(spans)} runs of {min(minutes):.0f} to {max(minutes):.0f} min each from first start to end "
        f"(two at a time, beside other jobs; a resumed run counts from its first start); "
        f"first start to last end {span:.0f} min"
    )


def write_readme(
    results: Path, profile: str, command: str, wall: float, panels, seeds: str, variants
) -> None:
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    table = (
        (results / "tables" / "final_scores.md").read_text()
        if (results / "tables" / "final_scores.md").exists()
        else ""
    )
    figures = sorted(p.name for p in (results / "figures").glob("*.png"))
    verdict = claim1_verdict(results) if profile == "quick" else []
    lines = [
        f"# Results: `{profile}` profile",
        "",
        f"- command: `{command}`",
        f"- commit: `{commit}`",
        f"- machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or 'cpu'}, "
        f"torch {torch.__version__}, CPU only",
        f"- wall time of this command: {wall / 60:.1f} min (finished runs are skipped); "
        f"the runs: {run_times(results, profile, panels, variants)}",
        f"- panels: {', '.join(f'{d} ({a})' for d, a in panels)}; variants: {', '.join(variants)}; seeds: {seeds}",
        "",
        *verdict,
        "## Final scores",
        "",
        table,
        "",
        "## Figures",
        "",
        *[f"- [`figures/{name}`](figures/{name})" for name in figures],
        "",
        *(
            [
                "## Benchmark",
                "",
                "[`BENCH.md`](BENCH.md): what `make bench` measured (`bench.json`) and what each",
                "gap to its target is made of.",
                "",
            ]
            if (results / "BENCH.md").exists()
            else []
        ),
        "The MLflow store (`mlflow.db`), the run folders (checkpoints, Rerun recordings) and the",
        "artifacts stay out of git; `serlfd runs` lists them on the machine that made them.",
    ]
    (results / "README.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--profile", default=os.environ.get("PROFILE", "quick"), choices=sorted(PANELS)
    )
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--yes", action="store_true", help="do not ask before a long (paper) run")
    args = parser.parse_args()
    profile, results = args.profile, args.results
    panels, seeds, variants = PANELS[profile], SEEDS[profile], VARIANT_SETS[profile]
    n_seeds = len(seeds.split(","))

    print(
        f"reproduce-paper, profile {profile}: {len(panels)} panels x {len(variants)} variants "
        f"({', '.join(variants)}) x {n_seeds} seeds"
    )
    with output_to(results / PROGRESS_DIR / "estimate.log"):  # the calibration's pybullet banner
        estimate = estimate_grid(
            panels, profile, list(variants), n_seeds=n_seeds, workers=args.workers
        )
    print(estimate.describe())
    if profile == "paper" and not args.yes and sys.stdin.isatty():
        if input("continue? [y/N] ").strip().lower() != "y":
            sys.exit(1)

    t0 = time.perf_counter()
    resume = "make reproduce-paper" + ("" if profile == "quick" else f" PROFILE={profile}")
    for domain, agent in panels:
        print(f"== ablate {domain} / {agent}", flush=True)
        out = ablate(
            domain,
            agent,
            ",".join(variants),
            seeds,
            profile,
            results,
            workers=args.workers,
            command=resume,
            progress=GridProgress(title=f"{domain} / {agent}"),  # live table, or log lines
        )
        print(f"   {len(out['ran'])} ran, {len(out['skipped'])} skipped", flush=True)

    figures = results / "figures"
    labels = ",".join(variants)  # this grid's runs only, not other configurations of the store
    curves_command(results=results, profile=profile, out=figures / "curves", label=labels)
    curves_command(
        results=results, profile=profile, minmax=True, out=figures / "curves.minmax", label=labels
    )
    table_command(
        results=results, profile=profile, out=results / "tables" / "final_scores", label=labels
    )
    for domain, agent in panels:
        best = best_explained_run(results, domain, agent, profile)
        if best is not None:
            run_id, episode, swapped = best
            explain_command(
                run=run_id,
                episode=episode,
                swapped=swapped,
                results=results,
                out=figures / f"explain_{domain}_{agent}_se",
            )
    wall = time.perf_counter() - t0
    command = "make reproduce-paper" + ("" if profile == "quick" else f" PROFILE={profile}")
    write_readme(results, profile, command, wall, panels, seeds, variants)
    print(f"reproduce-paper done in {wall / 60:.1f} min; see {results / 'README.md'}")


if __name__ == "__main__":
    from serlfd_cli.ablate import GridInterrupted
    from serlfd_cli.errors import SerlfdError

    try:
        main()
    except GridInterrupted as stop:  # one line: what ran, what finished, how to resume
        print(stop.line(), file=sys.stderr, flush=True)
        sys.exit(stop.exit_code)
    except SerlfdError as err:
        print(f"error: {err.line()}", file=sys.stderr, flush=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        print("interrupted; resume with: make reproduce-paper", file=sys.stderr, flush=True)
        sys.exit(130)
