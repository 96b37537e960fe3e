"""Claim 1 in the open: the pre-registered explainer search, its confirmation, and the controls.

Every stage is a set of `serlfd ablate` grids (tracked, resumable: rerun a stage after a kill and
finished runs are skipped), two runs at a time on this 2-core machine. The plan itself, written
before any run, is in results/claim1/README.md; this file is that plan as data.

    python scripts/claim1.py search      # the screen: every configuration on the search seed
    python scripts/claim1.py pick        # the screen's table and the winner (results/claim1/)
    python scripts/claim1.py confirm     # Push-Simple, seeds 777, 92, 450: rlfd, se (literal), chosen
    python scripts/claim1.py controls    # frozen SE-Net, constant step cost
    python scripts/claim1.py claim1      # confirm and controls in one pool
    python scripts/claim1.py push        # Robot-Push: rlfd, literal, chosen
    python scripts/claim1.py all         # confirm, controls and push in one pool
    python scripts/claim1.py decompose   # after the plan: se-nu and se-nrs with the chosen SE-Net
    python scripts/claim1.py report      # table, curves, diagnostics, explanation figures
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from serlfd_cli.ablate import ablate

OUT = Path("results/claim1")
RESULTS = Path("results")
DOMAIN, AGENT = "robot-push-simple", "td3"
PROFILE = "quick"  # 1,000 episodes at the paper's settings

SEARCH_SEEDS = "11"
SEARCH_EPISODES = 300
CONFIRM_SEEDS = "777,92,450"
SCREEN_WINDOW = 50  # the screen's last episodes averaged by the pick rule

# label -> recipe overrides of the SE-Net (and, where marked in AGENT_FIELDS, of the agent).
CONFIGS: dict[str, list[str]] = {
    "literal": [],
    "r0": ["senet.reward_weight=0"],
    "lq0": ["td3.log_q_constant=0"],
    "r0-lq0": ["senet.reward_weight=0", "td3.log_q_constant=0"],
    "r0-gauss": ["senet.reward_weight=0", "td3.log_q=gaussian"],
    "r0-lq0-norm": ["senet.reward_weight=0", "td3.log_q_constant=0", "senet.u_in_state=normalise"],
    "r0-onehot": ["senet.reward_weight=0", "senet.encoding=onehot"],
    "authors": [
        "senet.encoding=onehot",
        "senet.log_p_clamp=50",
        "senet.u_in_state=clip",
        "td3.target_noise_schedule=exploration",
    ],
}
# Fields that change the agent itself: a configuration using one also runs TD3fD with it.
AGENT_FIELDS = ("td3.target_noise_schedule", "td3.target_noise", "train.updates_during_random")


def agent_overrides(overrides: list[str]) -> list[str]:
    return [o for o in overrides if o.split("=")[0] in AGENT_FIELDS]


def run_cells(cells: list[tuple[str, str, str, list[str], str, str]], workers: int = 2) -> None:
    """Each cell (domain, variant, label, overrides, seeds, profile) is one `serlfd ablate`; two at a time."""

    def one(cell):
        cell = cell() if callable(cell) else cell  # a deferred cell is decided when it starts
        if cell is None:
            return
        domain, variant, label, overrides, seeds, profile = cell
        overrides = overrides() if callable(overrides) else overrides
        print(
            f"== {domain} {variant} as {label} seeds {seeds}: {' '.join(overrides) or '(recipe)'}",
            flush=True,
        )
        out = ablate(
            domain,
            AGENT,
            variant,
            seeds,
            profile,
            RESULTS,
            workers=1,
            overrides=tuple(overrides),
            label=label,
            threads=1,
            on_done=lambda job, res, err: print(
                f"   {label} seed {job.seed}: "
                + (
                    f"failed: {err}"
                    if err
                    else f"score100 {res['score_100']:.2f} ({res['wall_seconds']:.0f} s)"
                ),
                flush=True,
            ),
        )
        print(f"   {label}: {len(out['ran'])} ran, {len(out['skipped'])} skipped", flush=True)

    # one seed per job: split multi-seed cells so two runs are always in flight
    jobs = []
    for cell in cells:
        if callable(cell):
            jobs.append(cell)
            continue
        d, v, lab, o, seeds, p = cell
        jobs += [(d, v, lab, o, s, p) for s in seeds.split(",")]
    failures = []
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(one, job): job for job in jobs}
        for future, job in futures.items():
            if future.exception() is not None:
                failures.append(f"{getattr(job, '__name__', job)}: {future.exception()!r}")
    if failures:
        sys.exit("failed (rerun the stage: finished runs are skipped): " + " | ".join(failures))


def chosen() -> tuple[str, list[str]]:
    path = OUT / "chosen.json"
    if not path.exists():
        sys.exit(f"{path}: run `python scripts/claim1.py pick` first")
    data = json.loads(path.read_text())
    return data["config"], data["overrides"]


def histories(profile: str = PROFILE) -> pd.DataFrame:
    from serlfd_cli.plots.data import load_histories
    from serlfd_cli.tracking.mlflow import resolve_tracking_uri

    return load_histories(resolve_tracking_uri(RESULTS), profile=profile)


def search() -> None:
    run_cells(
        [
            (
                DOMAIN,
                "se",
                f"search-{name}",
                [*o, f"train.episodes={SEARCH_EPISODES}"],
                SEARCH_SEEDS,
                PROFILE,
            )
            for name, o in CONFIGS.items()
        ]
    )


def pick() -> None:
    """The pre-registered rule: the highest mean, over the screen's last SCREEN_WINDOW episodes,
    of (held-out AUC + explanation accuracy) / 2; within 0.02 of the best, the higher score_100."""
    df = histories()
    rows = []
    for name in CONFIGS:
        runs = df[df.variant == f"search-{name}"]
        if runs.empty:
            rows.append({"config": name, "status": "not run"})
            continue
        last = runs[runs.episode > runs.episode.max() - SCREEN_WINDOW]
        auc, expl = last.se_heldout_auc.mean(), last.se_explanation_accuracy.mean()
        rows.append(
            {
                "config": name,
                "overrides": " ".join(CONFIGS[name]) or "(paper)",
                "episodes": int(runs.episode.max()),
                "heldout_auc": auc,
                "heldout_acc": last.se_heldout_acc.mean(),
                "heldout_loss": last.se_heldout_loss.mean(),
                "explanation_accuracy": expl,
                "explanation_accuracy_abs": last.se_explanation_accuracy_abs.mean(),
                "delta_h_success": last.se_delta_h_success.mean(),
                "delta_h_failure": last.se_delta_h_failure.mean(),
                "shaping_batch": last.shaping_batch.mean(),
                "u_abs_mean": last.se_u_abs_mean.mean(),
                "score_100": float(runs.sort_values("episode").score_100.iloc[-1]),
                "one_object_rate_100": float(
                    runs.sort_values("episode").one_object_rate_100.iloc[-1]
                ),
                "screen": (auc + expl) / 2,
            }
        )
    table = pd.DataFrame(rows)
    OUT.mkdir(parents=True, exist_ok=True)
    table.to_csv(OUT / "search.csv", index=False, float_format="%.4f")
    done = table.dropna(subset=["screen"]) if "screen" in table else table.iloc[0:0]
    if len(done) < len(CONFIGS):
        print(table.to_string(index=False))
        sys.exit(f"{len(CONFIGS) - len(done)} configurations not screened yet")
    best = done.screen.max()
    near = done[done.screen >= best - 0.02]
    winner = near.sort_values("score_100", ascending=False).iloc[0].config
    (OUT / "chosen.json").write_text(
        json.dumps({"config": winner, "overrides": CONFIGS[winner]}, indent=2) + "\n"
    )
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"chosen: {winner} ({' '.join(CONFIGS[winner]) or 'the paper'})")


def chosen_cells(domain: str) -> list:
    """The chosen explainer's runs (and TD3fD with its agent fields, if it has any), deferred:
    decided when each run starts, so a pool may be launched before the pick."""
    cells: list = []
    for seed in CONFIRM_SEEDS.split(","):

        def chosen_se(seed=seed):
            name, overrides = chosen()
            return (domain, "se", f"se-{name}", overrides, seed, PROFILE)

        cells.append(chosen_se)
    for seed in CONFIRM_SEEDS.split(","):

        def chosen_rlfd(seed=seed):
            name, overrides = chosen()
            if not agent_overrides(overrides):
                return None  # TD3fD itself is the baseline
            return (domain, "rlfd", f"rlfd-{name}", agent_overrides(overrides), seed, PROFILE)

        cells.append(chosen_rlfd)
    return cells


def confirm_cells() -> list:
    """Literal TD3fD+SE and TD3fD (the quick grid), then the chosen explainer."""
    return [
        (DOMAIN, "se", "se", [], CONFIRM_SEEDS, PROFILE),
        (DOMAIN, "rlfd", "rlfd", [], CONFIRM_SEEDS, PROFILE),
        *chosen_cells(DOMAIN),
    ]


def measured_shaping() -> float:
    """The mean shaping term per agent update over every episode of the literal +SE runs."""
    df = histories()
    se = df[(df.domain == DOMAIN) & (df.variant == "se")]
    if se.empty or se.shaping_batch.isna().all():
        sys.exit("no finished literal +SE runs with shaping_batch yet: run `confirm` first")
    return float(np.nanmean(se.shaping_batch))


def control_cells() -> list:
    def step_cost() -> list[str]:
        cost = measured_shaping()
        print(f"step cost = mean shaping of the literal +SE runs = {cost:.5f}", flush=True)
        return [f"train.step_cost={cost:.5f}"]

    return [
        (DOMAIN, "se", "se-frozen", ["senet.updates_per_episode=0"], CONFIRM_SEEDS, PROFILE),
        (DOMAIN, "rlfd", "rlfd-stepcost", step_cost, CONFIRM_SEEDS, PROFILE),
    ]


def confirm() -> None:
    run_cells(confirm_cells())


def controls() -> None:
    run_cells(control_cells())


def claim1() -> None:
    """confirm, then the controls, in one pool (the step cost is measured when its runs start)."""
    run_cells(confirm_cells() + control_cells())


def push_cells() -> list:
    return [
        ("robot-push", "rlfd", "rlfd", [], CONFIRM_SEEDS, PROFILE),
        ("robot-push", "se", "se", [], CONFIRM_SEEDS, PROFILE),
        *chosen_cells("robot-push"),
    ]


def push() -> None:
    run_cells(push_cells())


def decompose_cells() -> list:
    """After the plan: the paper's own ablations with the chosen SE-Net, to split its gain into
    the shaping (``se-nu``: no u in the agent's state) and u as inputs (``se-nrs``: no shaping)."""
    cells: list = []
    for variant in ("se-nu", "se-nrs"):
        for seed in CONFIRM_SEEDS.split(","):

            def cell(variant=variant, seed=seed):
                name, overrides = chosen()
                return (DOMAIN, variant, f"{variant}-{name}", overrides, seed, PROFILE)

            cells.append(cell)
    return cells


def decompose() -> None:
    run_cells(decompose_cells())


def all_stages() -> None:
    """Everything after the pick, in order of priority, in one pool of two."""
    run_cells(confirm_cells() + control_cells() + push_cells())


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "stage",
        choices=[
            "search",
            "pick",
            "confirm",
            "controls",
            "claim1",
            "push",
            "all",
            "decompose",
            "report",
        ],
    )
    args = parser.parse_args()
    if args.stage == "report":
        from claim1_report import report  # scripts/claim1_report.py

        report()
        return
    {"all": all_stages}.get(args.stage, globals().get(args.stage))()


if __name__ == "__main__":
    main()
