"""`python scripts/claim1.py report`: claim 1's table, differences, curves, diagnostics and
explanation figures, from the tracked runs, into results/claim1/.

Labels in the outputs: ``rlfd`` (TD3fD), ``se`` (TD3fD+SE with the chosen explainer),
``se-literal`` (TD3fD+SE as the paper writes it), ``se-frozen`` (SE-Net frozen at its initial
weights), ``rlfd-stepcost`` (TD3fD with a constant step cost equal to the literal runs' mean
shaping), ``se-nu`` and ``se-nrs`` (the paper's ablations with the chosen SE-Net);
``rlfd-<config>`` where the chosen configuration also changes the agent.

The pieces (``load``, ``write_tables``, ``write_figures``, ``explanation_figures``) also write
``results/claim3-sac/`` (``scripts/claim3_sac.py report``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from serlfd_cli.plots.table import bootstrap_difference_ci, final_scores, results_table

OUT = Path("results/claim1")
RESULTS = Path("results")
PROFILE = "quick"
DOMAINS = ("robot-push-simple", "robot-push")
CONTROLS = ("se-frozen", "rlfd-stepcost")  # each +SE group is also compared with these


def relabel(df: pd.DataFrame, chosen: str) -> pd.DataFrame:
    """The claim-1 labels (see the module docstring); the search's runs are left out."""
    df = df[~df.variant.str.startswith("search-")].copy()
    mapping = {"se": "se-literal", f"se-{chosen}": "se"}
    mapping |= {f"{v}-{chosen}": v for v in ("se-nu", "se-nrs")}  # the decomposition's runs
    df["variant"] = df.variant.map(lambda v: mapping.get(v, v))
    return df


def load(agent: str) -> tuple[str, pd.DataFrame]:
    """The tracking URI and the finished quick-profile histories of one agent on DOMAINS."""
    from serlfd_cli.plots.data import load_histories
    from serlfd_cli.tracking.mlflow import resolve_tracking_uri

    uri = resolve_tracking_uri(RESULTS)
    df = load_histories(uri, profile=PROFILE)
    return uri, df[df.domain.isin(DOMAINS) & (df.agent == agent)]


def final_rates(df: pd.DataFrame, episode: int, column: str) -> float:
    at = df[df.episode == episode]
    return (
        float(at[column].mean()) if column in at and not at[column].isna().all() else float("nan")
    )


def write_tables(df: pd.DataFrame, out: Path, pairs: Iterable[tuple[str, str]]) -> None:
    """``final_scores.csv`` (with success and one-object rates) and ``differences.csv``: the
    95% bootstrap CI of each (label, vs) pair's difference of final scores, per domain."""
    table = results_table(df)
    extra = []
    for _, row in table.iterrows():
        group = df[
            (df.domain == row.domain) & (df.agent == row.agent) & (df.variant == row.variant)
        ]
        extra.append(
            {
                "success_rate": final_rates(group, row.final_episode, "success_rate_100"),
                "one_object_rate": final_rates(group, row.final_episode, "one_object_rate_100"),
            }
        )
    table = pd.concat([table, pd.DataFrame(extra, index=table.index)], axis=1)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "final_scores.csv", index=False)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.2f}"))

    diffs = []
    pairs = list(pairs)
    for domain in DOMAINS:
        here = df[df.domain == domain]
        labels = set(here.variant)
        for label, vs in pairs:
            if not {label, vs} <= labels:
                continue
            _, scores = final_scores(here[here.variant == label])
            _, base_scores = final_scores(here[here.variant == vs])
            if len(scores) < 2 or len(base_scores) < 2:
                continue
            d, low, high = bootstrap_difference_ci(scores.to_numpy(), base_scores.to_numpy())
            diffs.append(
                {
                    "domain": domain,
                    "label": label,
                    "vs": vs,
                    "difference": d,
                    "ci_low": low,
                    "ci_high": high,
                }
            )
    pd.DataFrame(diffs).to_csv(out / "differences.csv", index=False, float_format="%.3f")
    print(pd.DataFrame(diffs).to_string(index=False, float_format=lambda v: f"{v:.2f}"))


def write_figures(df: pd.DataFrame, out: Path) -> None:
    """``curves`` (mean ± std over seeds) and ``diagnostics_<domain>``, as PNG and PDF."""
    from serlfd_cli.plots.curves import plot_curves, save_figure
    from serlfd_cli.plots.diagnostics import plot_diagnostics

    save_figure(plot_curves(df, smooth=1), out / "curves")
    for domain in sorted(set(df.domain)):
        save_figure(plot_diagnostics(df[df.domain == domain]), out / f"diagnostics_{domain}")


def explanation_figures(uri: str, out: Path, agent: str, labels: dict[str, str]) -> None:
    """The closing swapped-layout episode of the best finished run of each stored label (the
    ``serlfd.label`` tag) and domain, as ``explain_<domain>_<name>_swapped``."""
    from serlfd_cli.plots.cli import explain_command, recorded_episodes
    from serlfd_cli.runs import runs_table
    from serlfd_cli.tracking.mlflow import open_client

    client = open_client(uri)
    runs = runs_table(uri)
    runs = runs[(runs.profile == PROFILE) & (runs.status == "FINISHED") & (runs.agent == agent)]
    for domain in DOMAINS:
        for label, name in labels.items():
            rows = runs[(runs.domain == domain) & (runs.label == label)]
            for _, row in rows.sort_values("score_100", ascending=False).iterrows():
                episodes = recorded_episodes(client, row.run_id, swapped=True)
                if episodes:
                    explain_command(
                        run=row.run_id,
                        episode=episodes[-1],
                        swapped=True,
                        results=RESULTS,
                        out=out / f"explain_{domain}_{name}_swapped",
                        log_to_mlflow=False,
                    )
                    break


def report() -> None:
    chosen = json.loads((OUT / "chosen.json").read_text())["config"]
    uri, df = load("td3")
    df = relabel(df, chosen)
    pairs = [(label, "rlfd") for label in sorted(set(df.variant) - {"rlfd"})]
    pairs += [(se, control) for se in ("se", "se-literal") for control in CONTROLS]
    pairs += [("se", part) for part in ("se-nu", "se-nrs")]  # what each part of SE keeps
    write_tables(df, OUT, pairs)
    write_figures(df, OUT)
    explanation_figures(
        uri, OUT, "td3", {"se": "literal", f"se-{chosen}": "chosen", "se-frozen": "frozen"}
    )
