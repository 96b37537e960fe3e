"""``serlfd study report``: a study's tables, figures and verdicts, from its ledger alone.

Into ``results/<study>/``:

- ``final_scores.csv``: per panel and arm, n, the final episode, mean ± std, IQM with its
  bootstrap interval, the success and one-object rates, and the paper's number (``stats``);
- ``comparisons.csv``: every comparison of the study file on every panel both arms ran (and again
  on the ``unseen_seeds`` alone): n, the difference with Welch's interval, both p values, the
  probability of improvement, and the rule's verdict;
- ``screen.csv`` for a search study (its pick rule);
- ``curves.png`` (mean ± std over seeds) and ``diagnostics_<domain>.png``;
- ``README.md``: the question, the plan, the tables and the figures, then the study's own reading
  (``notes.md`` beside it, written by hand) when there is one.

``write_claims`` gathers every study's claim rows into ``results/claims.csv``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from serlfd_cli.errors import SerlfdError
from serlfd_cli.studies import stats
from serlfd_cli.studies.run import ledger_for
from serlfd_cli.studies.schema import Cell, Study, list_studies

CLAIM_COLUMNS = [
    "claim",
    "domain",
    "agent",
    "arm_a",
    "arm_b",
    "n_a",
    "n_b",
    "episodes",
    "diff",
    "ci_low",
    "ci_high",
    "p",
    "p_holm",
    "p_rank",
    "verdict",
    "study",
    "metric",
    "seeds",
    "mean_a",
    "mean_b",
    "paper_a",
    "paper_b",
    "test",
    "superseded_by",
    "budget",  # the study's planned train.episodes: the panel's label while "episodes" is empty
]


STATISTIC_COLUMNS = {"final_score": "score_100", "final_success": "success_rate_100"}
RULE_STATISTIC_WORDS = {  # what the rule compares, and the unit of its smallest gain
    "final_score": (
        "the final score (each seed's mean of its last 100 training episodes)",
        " points",
    ),
    "final_success": (
        "the final success rate (each seed's share of successes in its last 100 training episodes)",
        " (a share of the episodes)",
    ),
}


def final_scores(runs: pd.DataFrame, column: str = "score_100") -> tuple[int, dict[int, float]]:
    """(the last episode every run reached, seed -> ``column`` there)."""
    if runs.empty:
        return -1, {}
    last = int(runs.groupby("seed").episode.max().min())
    at = runs[runs.episode == last].groupby("seed")[column].last()
    return last, {int(k): float(v) for k, v in at.items()}


def _rate(runs: pd.DataFrame, episode: int, column: str) -> float:
    if column not in runs:
        return math.nan
    at = runs[runs.episode == episode][column]
    return float(at.mean()) if at.notna().any() else math.nan


def arm_table(study: Study, df: pd.DataFrame) -> pd.DataFrame:
    from serlfd_cli.plots.data import variant_label

    rows = []
    for panel in study.panels:
        domain, _, agent = panel.partition("/")
        for arm in study.arms:
            if panel not in study.arm_panels(arm):
                continue
            runs = df[(df.domain == domain) & (df.agent == agent) & (df.variant == arm.label)]
            episode, scores = final_scores(runs)
            s = stats.arm_stats(np.array(list(scores.values())))
            rows.append(
                {
                    "domain": domain,
                    "agent": agent,
                    "arm": arm.label,
                    "variant": arm.variant,
                    "label": variant_label(arm.label, agent),
                    "n": s.n,
                    "planned": len(study.arm_seeds(arm, panel)),
                    "final_episode": episode if s.n else None,
                    "mean": s.mean,
                    "std": s.std,
                    "iqm": s.iqm,
                    "iqm_low": s.iqm_low,
                    "iqm_high": s.iqm_high,
                    "success_rate": _rate(runs, episode, "success_rate_100"),
                    "one_object_rate": _rate(runs, episode, "one_object_rate_100"),
                    "paper": study.paper.get(panel, {}).get(arm.label, math.nan),
                    "seeds": " ".join(
                        f"{k}:{scores[k]:.2f}" for k in study.arm_seeds(arm, panel) if k in scores
                    ),
                    "about": arm.about,
                }
            )
    return pd.DataFrame(rows)


EVAL_FIELDS = ("episodes", "seed", "score_mean", "score_std", "success_rate")


def eval_of(entry) -> dict[str, float] | None:
    """The entry's ``serlfd eval`` record (``extra.eval``, written by ``study run`` for a study
    with ``eval_episodes``), checked as data from someone else; None where it has none."""
    record = entry.extra.get("eval") if isinstance(entry.extra, dict) else None
    if record is None:
        return None
    where = f"ledger entry {entry.panel} {entry.arm} seed {entry.seed}"
    if not isinstance(record, dict) or set(record) != set(EVAL_FIELDS):
        raise SerlfdError(f"{where}: not an eval record", field="extra.eval")
    for key in EVAL_FIELDS:
        value = record[key]
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
        ):
            raise SerlfdError(
                f"{where}: {value!r} is not a finite number", field=f"extra.eval.{key}"
            )
    return record


def eval_table(study: Study, entries: dict) -> pd.DataFrame:
    """Per panel and arm: the greedy policy's scores on fresh seeds (``serlfd eval``), the mean
    and std over seeds of each seed's mean, its success rate, and how many seeds have one."""
    rows = []
    for panel in study.panels:
        for arm in study.arms:
            if panel not in study.arm_panels(arm):
                continue
            records = [
                r
                for cell, entry in entries.items()
                if cell.panel == panel and cell.arm == arm.label
                for r in [eval_of(entry)]
                if r is not None
            ]
            means = np.array([r["score_mean"] for r in records])
            rows.append(
                {
                    "panel": panel,
                    "arm": arm.label,
                    "n": len(records),
                    "mean": float(means.mean()) if len(means) else math.nan,
                    "std": float(means.std(ddof=1)) if len(means) > 1 else math.nan,
                    "success_rate": (
                        float(np.mean([r["success_rate"] for r in records]))
                        if records
                        else math.nan
                    ),
                }
            )
    return pd.DataFrame(rows)


def last_means(runs: pd.DataFrame, metric: str, window: int = 100) -> dict[int, float]:
    """seed -> the mean of ``metric`` over the run's last ``window`` episodes."""
    out = {}
    for seed, run in runs.groupby("seed"):
        if metric in run:
            last = run[run.episode > run.episode.max() - window][metric]
            if last.notna().any():
                out[int(seed)] = float(last.mean())
    return out


def comparison_table(study: Study, df: pd.DataFrame) -> pd.DataFrame:
    """Every comparison on every panel both arms ran, on their common seeds (and the unseen ones
    alone): the final score, and each diagnostic the comparison names with its margin."""
    rows = []
    rule = study.rule
    for comparison in study.comparisons:
        seed_sets = [("planned", comparison.seeds)]
        if study.unseen_seeds and comparison.seeds is None:
            seed_sets.append(("unseen", study.unseen_seeds))
        checks = [(rule.statistic, comparison.margin), *comparison.metrics.items()]
        for panel in study.comparison_panels(comparison):
            domain, _, agent = panel.partition("/")
            here = df[(df.domain == domain) & (df.agent == agent)]
            seeds_a = study.arm_seeds(study.arm(comparison.a), panel)
            common = [s for s in seeds_a if s in study.arm_seeds(study.arm(comparison.b), panel)]
            budget = study.recipe(Cell(panel, comparison.a, 0)).train.episodes
            for which, only in seed_sets:
                only = common if only is None else only
                for metric, margin in checks:
                    sides = []
                    for label in (comparison.a, comparison.b):
                        runs = here[(here.variant == label) & here.seed.isin(only)]
                        episode, scores = final_scores(runs, STATISTIC_COLUMNS[rule.statistic])
                        if metric != rule.statistic:
                            scores = last_means(runs, metric)
                        sides.append((episode, scores))
                    (ep_a, a), (ep_b, b) = sides
                    result = stats.compare(
                        np.array(list(a.values())), np.array(list(b.values())), rule, margin
                    )
                    test = f"{rule.test} {1 - rule.level:.0%}, n>={rule.min_seeds}, " + (
                        f"min effect {rule.min_effect:g}"
                        if margin is None
                        else f"non-inferiority margin {margin:g}"
                    )
                    rows.append(
                        {
                            "claim": comparison.claim if which == "planned" else None,
                            "domain": domain,
                            "agent": agent,
                            "arm_a": comparison.a,
                            "arm_b": comparison.b,
                            "metric": metric,
                            "seeds": " ".join(map(str, only)),
                            "seed_set": which,
                            "n_a": result.n_a,
                            "n_b": result.n_b,
                            "episodes": min(ep_a, ep_b) if a and b else None,
                            "budget": budget,
                            "mean_a": float(np.mean(list(a.values()))) if a else math.nan,
                            "mean_b": float(np.mean(list(b.values()))) if b else math.nan,
                            "diff": result.diff,
                            "ci_low": result.ci_low,
                            "ci_high": result.ci_high,
                            "p": result.p(rule),
                            "p_welch": result.p_welch,
                            "p_permutation": result.p_permutation,
                            "p_rank": stats.rank_p(
                                np.array(list(a.values())), np.array(list(b.values()))
                            ),
                            "p_improvement": result.p_improvement,
                            "pi_low": result.pi_low,
                            "pi_high": result.pi_high,
                            "verdict": result.verdict,
                            "test": test,
                            "paper_a": study.paper.get(panel, {}).get(comparison.a, math.nan),
                            "paper_b": study.paper.get(panel, {}).get(comparison.b, math.nan),
                        }
                    )
    table = pd.DataFrame(rows)
    if len(table):  # Holm over the family: the study's planned comparisons of its statistic
        family = (table.seed_set == "planned") & (table.metric == rule.statistic)
        table["p_holm"] = math.nan
        table.loc[family, "p_holm"] = stats.holm(list(table.loc[family, "p"]))
    return table


def screen_table(study: Study, df: pd.DataFrame) -> pd.DataFrame:
    """The search's rule: mean of the screen metrics over the last ``window`` episodes; within
    ``tie`` of the best, the higher final score wins (``picked``)."""
    screen = study.screen
    rows = []
    for arm in study.arms:
        runs = df[df.variant == arm.label]
        if runs.empty:
            rows.append({"arm": arm.label, "about": arm.about, "episodes": 0})
            continue
        last = runs[runs.episode > runs.episode.max() - screen.window]
        row = {"arm": arm.label, "about": arm.about, "episodes": int(runs.episode.max())}
        for metric in screen.metrics:
            row[metric] = float(last[metric].mean()) if metric in last else math.nan
        row["screen"] = float(np.mean([row[m] for m in screen.metrics]))
        row["score_100"] = float(runs.sort_values("episode").score_100.iloc[-1])
        rows.append(row)
    table = pd.DataFrame(rows)
    table["picked"] = False
    done = table.dropna(subset=["screen"]) if "screen" in table else table.iloc[0:0]
    if len(done) == len(study.arms):
        near = done[done.screen >= done.screen.max() - screen.tie]
        table.loc[near.score_100.idxmax(), "picked"] = True
    return table


def discriminator_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per run with an SE-Net: the discriminator's training-batch guards and the SE-Net's
    diagnostics, averaged over its first 100 and its last 100 episodes (the log q range: its
    min and max over the window)."""
    from serlfd_cli.plots.data import DISCRIMINATOR_METRICS

    guards = [
        *DISCRIMINATOR_METRICS,
        "se_heldout_auc",
        "se_explanation_accuracy",
        "shaping_success",
        "shaping_failure",
        "se_u_abs_mean",
    ]
    guards = [g for g in guards if g in df]
    rows = []
    for (domain, agent, label, seed), run in df.groupby(["domain", "agent", "variant", "seed"]):
        if not guards or run[guards].isna().all().all():
            continue  # no SE-Net
        last = run.episode.max()
        for window, part in (
            ("first100", run[run.episode <= 100]),
            ("last100", run[run.episode > last - 100]),
        ):
            row = {"domain": domain, "agent": agent, "arm": label, "seed": seed, "window": window}
            row |= {g: part[g].mean() for g in guards}
            if "se_log_q_min" in part:
                row["se_log_q_min"] = part.se_log_q_min.min()
                row["se_log_q_max"] = part.se_log_q_max.max()
            rows.append(row)
    return pd.DataFrame(rows)


def _fmt(value, digits: int = 1, sign: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:{sign}.{digits}f}"


def _signed(value, digits: int = 1) -> str:
    return _fmt(value, digits, "+")


def score_digits(domain: str) -> int:
    """The decimals a domain's scores get in the tables (its ``DomainSpec.score_digits``)."""
    from serlfd_cli.envs import DOMAINS

    spec = DOMAINS.get(domain)
    return 1 if spec is None else spec.score_digits


def metric_digits(domain: str, metric: str = "final_score") -> int:
    """The decimals a comparison's numbers get: the domain's for a score, three for a share, an
    AUC or an accuracy (0.727 is not 0.7)."""
    return score_digits(domain) if metric == "final_score" else 3


def _p(value) -> str:
    return "–" if value is None or math.isnan(value) else f"{value:.3f}"


def _claim(value) -> str:
    """A comparison's claim for a table: the paper's number, a tag such as ``precision``, or
    ``control``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "control"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _percent(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.0%}"


def markdown(
    study: Study,
    arms: pd.DataFrame,
    comps: pd.DataFrame,
    screen,
    machines: list[str] = (),
    prereg: str | None = None,
    evals: pd.DataFrame | None = None,
    elsewhere: list[str] | None = None,
) -> str:
    from serlfd_cli.plots.data import domain_title

    lines = [f"# Study {study.name}", "", f"**Question.** {study.question}", ""]
    lines += [
        f"**Plan** (`studies/{study.name}.yaml`, written {study.written}): the `{study.profile}` "
        f"profile{f', {study.episodes:,} episodes' if study.episodes else ''}, seeds "
        f"{', '.join(map(str, study.seeds))}"
        + (f" (unseen: {', '.join(map(str, study.unseen_seeds))})" if study.unseen_seeds else "")
        + ".",
        "",
        f"**Rule**: {RULE_STATISTIC_WORDS[study.rule.statistic][0]}; "
        f"{study.rule.test} test at level {study.rule.level:g}; a comparison "
        f"**holds** when both arms have at least {study.rule.min_seeds} seeds and the "
        f"{1 - study.rule.level:.0%} interval of the difference lies above 0, **fails** when it "
        f"lies below {study.rule.min_effect:g}{RULE_STATISTIC_WORDS[study.rule.statistic][1]} "
        "(the smallest gain that counts), and is **undecided** otherwise.",
        "",
        *([prereg, ""] if prereg else []),
        "Statistics: mean ± std over seeds; IQM with a 95% stratified bootstrap interval "
        "(rliable; with 3 seeds the IQM is the mean and the interval lies within the seeds' "
        "range); Welch's 95% interval and p; beside them, for robustness only (the verdict is "
        "the rule's), Holm's adjustment of the rule's p over this study's planned comparisons "
        "(its family), the exact two-sided Mann-Whitney rank p, and the exact permutation p "
        "(scipy; with 3 against 3 neither rank nor permutation p can go below 0.1); the "
        "probability of improvement P(a > b) with its bootstrap interval.",
        "",
    ]
    if machines:
        lines += [
            "**Machines** (the ledger's records; `serlfd study verify` reruns a run and compares "
            "it bit for bit): " + "; ".join(machines) + ".",
            "",
        ]
    lines += _score_lines(arms)
    if evals is not None and len(evals):
        lines += _eval_lines(study, evals)
    if len(comps):
        lines += [
            "",
            "## Comparisons",
            "",
            "| claim | panel | a − b | of | seeds | n | difference [Welch 95% CI] | p (Welch) | p (Holm) | p (rank) | p (perm.) | P(a > b) [95% CI] | verdict |",
            "|---|---|---|---|---|--:|--:|--:|--:|--:|--:|--:|---|",
        ]
        for r in comps.itertuples(index=False):
            claim = _claim(r.claim)
            d = metric_digits(r.domain, r.metric)
            diff = f"{_signed(r.diff, d)} [{_signed(r.ci_low, d)}, {_signed(r.ci_high, d)}]"
            pi = (
                "–"
                if math.isnan(r.p_improvement)
                else f"{r.p_improvement:.2f} [{r.pi_low:.2f}, {r.pi_high:.2f}]"
            )
            lines.append(
                f"| {claim} | {domain_title(r.domain)} {r.agent.upper()} | `{r.arm_a}` − `{r.arm_b}` | "
                f"{r.metric.replace('_', ' ')} | {r.seeds} | {r.n_a} v {r.n_b} | {diff} | {_p(r.p_welch)} | {_p(r.p_holm)} | {_p(r.p_rank)} | {_p(r.p_permutation)} | "
                f"{pi} | **{r.verdict}** |"
            )
    lines += _settled_lines(study, comps, elsewhere or [])
    if screen is not None and len(screen):
        metrics = study.screen.metrics
        lines += [
            "",
            "## The screen",
            "",
            "| arm | what | " + " | ".join(metrics) + " | screen | score_100 | picked |",
        ]
        lines.append("|---|---|" + "--:|" * (len(metrics) + 2) + "---|")
        for r in screen.to_dict("records"):
            cells = [_fmt(r.get(m), 3) for m in metrics]
            lines.append(
                f"| `{r['arm']}` | {r['about']} | "
                + " | ".join(cells)
                + f" | {_fmt(r.get('screen'), 3)} | {_fmt(r.get('score_100'), 1)} | {'**yes**' if r.get('picked') else ''} |"
            )
    return "\n".join(lines) + "\n"


def _score_lines(arms: pd.DataFrame) -> list[str]:
    """The final scores table, an arm a row."""
    from serlfd_cli.plots.data import domain_title

    lines = [
        "## Final scores",
        "",
        "| panel | arm | what | n | mean ± std | IQM [95% CI] | seeds | success | one object | paper |",
        "|---|---|---|--:|--:|--:|---|--:|--:|--:|",
    ]
    for r in arms.itertuples(index=False):
        panel = f"{domain_title(r.domain)} {r.agent.upper()}"
        n = f"{r.n}" + ("" if r.n == r.planned else f" of {r.planned}")
        d = score_digits(r.domain)

        def score(value: float, d: int = d) -> str:  # as final_scores.csv holds it: claims agree
            return f"{round(value, 4):.{d}f}"

        ms = (
            "–" if r.n == 0 else score(r.mean) + ("" if math.isnan(r.std) else f" ± {score(r.std)}")
        )
        iqm = "–" if r.n == 0 else f"{score(r.iqm)} [{score(r.iqm_low)}, {score(r.iqm_high)}]"
        seeds = " / ".join(score(float(x.split(":")[1])) for x in r.seeds.split()) or "–"
        paper = "" if math.isnan(r.paper) else f"~{r.paper:g}"
        lines.append(
            f"| {panel} | `{r.arm}` ({r.label}) | {r.about} | {n} | {ms} | {iqm} | {seeds} | "
            f"{_percent(r.success_rate)} | {_percent(r.one_object_rate)} | {paper} |"
        )
    return lines


def _settled_lines(study: Study, comps: pd.DataFrame, elsewhere: list[str]) -> list[str]:
    """Under the comparisons: the rows a later study settles (``settled_elsewhere``)."""
    from serlfd_cli.plots.data import domain_title

    moved = [
        f"`{r.arm_a}` − `{r.arm_b}` on {domain_title(r.domain)} {r.agent.upper()} by {by}"
        for r, by in zip(comps.itertuples(index=False), elsewhere, strict=False)
        if by and r.seed_set == "planned" and r.metric == study.rule.statistic
    ]
    if not moved:
        return []
    return [
        "",
        "**Settled elsewhere.** A later study settles "
        + ("this comparison" if len(moved) == 1 else "these comparisons")
        + " with at least as many seeds, and `results/claims.csv` takes its verdict from "
        "there, not from this table: " + "; ".join(sorted(set(moved))) + ".",
    ]


def _eval_lines(study: Study, evals: pd.DataFrame) -> list[str]:
    from serlfd_cli.plots.data import domain_title

    lines = [
        "",
        f"## Evaluation: the greedy policy, {study.eval_episodes} episodes on fresh seeds",
        "",
        "Each finished run's final weights, its policy acting greedily (and, for +SE, its "
        "SE-Net's u in the state, as in training) from seeds it never trained on (`serlfd eval`; "
        "its seed + 100,000); nothing learns. Mean ± std over seeds of each seed's mean score.",
        "",
        "| panel | arm | n | eval score | success |",
        "|---|---|--:|--:|--:|",
    ]
    for r in evals.itertuples(index=False):
        domain, _, agent = r.panel.partition("/")
        d = score_digits(domain)
        score = (
            "–"
            if r.n == 0
            else f"{r.mean:.{d}f}" + ("" if math.isnan(r.std) else f" ± {r.std:.{d}f}")
        )
        lines.append(
            f"| {domain_title(domain)} {agent.upper()} | `{r.arm}` | {r.n} | {score} | "
            f"{_percent(r.success_rate)} |"
        )
    return lines


def explanation_figures(study: Study, results: Path) -> list[str]:
    """``explain_<domain>_<arm>_swapped``: for each panel and arm with an SE-Net, the best ledger
    run's closing greedy episode in the colour layout the demonstrations never show (see
    ``run_to_explain``). Without a store (a fresh checkout) the committed figures stay as they
    are."""
    from serlfd_cli.plots.commands import explain_command, recorded_episodes
    from serlfd_cli.tracking.lookup import store_missing
    from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri

    uri = resolve_tracking_uri(results)
    if store_missing(uri):
        return []
    client = open_client(uri)
    entries = ledger_for(study, results).entries()
    drawn = []
    for panel in study.panels:
        domain, _, agent = panel.partition("/")
        for arm in study.arms:
            if arm.variant == "rlfd" or panel not in study.arm_panels(arm):
                continue
            runs = [e for c, e in entries.items() if c.panel == panel and c.arm == arm.label]
            best_first = sorted(runs, key=lambda e: -_final(ledger_for(study, results), e))
            stem_ = Path(results) / study.name / f"explain_{domain}_{arm.label}_swapped"

            def recorded(entry):
                try:
                    return recorded_episodes(client, entry.run_id, swapped=True)
                except Exception:  # noqa: BLE001 - a run the store no longer has
                    return []

            picked = run_to_explain(best_first, recorded, stem_.with_suffix(".png").is_file())
            if picked is not None:
                entry, episodes = picked
                explain_command(
                    run=entry.run_id,
                    episode=episodes[-1],
                    swapped=True,
                    results=results,
                    out=stem_,
                    log_to_mlflow=False,
                )
                drawn.append(stem_.name)
    return drawn


def run_to_explain(best_first, recorded, committed: bool):
    """(run, its recorded episodes) to draw, or None to keep what is there.

    The best run (first of ``best_first``) when the store has its recording. When it does not
    (a later checkout keeps the ledger, not the store), a committed figure stays as it is, so
    that a fresh store holding only a weaker seed does not replace the best run's figure. Only
    an arm with no figure yet falls back to the best run the store still has."""
    for entry in best_first:
        episodes = recorded(entry)
        if episodes:
            return entry, episodes
        if committed:
            return None
    return None


def _final(ledger, entry) -> float:
    history = ledger.history(entry)
    return float(history.sort_values("episode").score_100.iloc[-1])


def report(name: str, results: Path = Path("results")) -> list[str]:
    """Write the study's outputs (see the module docstring); returns what it printed."""
    from serlfd_cli.plots.curves import plot_curves, save_figure
    from serlfd_cli.plots.diagnostics import plot_diagnostics
    from serlfd_cli.studies.run import settle

    # the reused studies' runs of this one come in first (and a stale ledger is refused)
    study = settle(name, results, use_store=False).study
    out = Path(results) / study.name
    df = ledger_for(study, results).histories()
    arms = arm_table(study, df)
    comps = comparison_table(study, df)
    screen = screen_table(study, df) if study.screen is not None else None
    out.mkdir(parents=True, exist_ok=True)
    arms.to_csv(out / "final_scores.csv", index=False, float_format="%.4f")
    comps.to_csv(out / "comparisons.csv", index=False, float_format="%.4f")
    if screen is not None:
        screen.to_csv(out / "screen.csv", index=False, float_format="%.4f")
    figures = []
    for kind in ("curves", "diagnostics_*", "discriminator_*"):  # none left from older runs
        for old in out.glob(f"{kind}.p[nd][gf]"):
            old.unlink()
    if not df.empty:
        from serlfd_cli.plots.diagnostics import DISCRIMINATOR_PANELS

        save_figure(plot_curves(df, smooth=1), out / "curves")
        figures.append("curves")
        discriminator = discriminator_table(df)
        if len(discriminator):
            discriminator.to_csv(out / "discriminator.csv", index=False, float_format="%.4g")
        for domain in sorted(set(df.domain)):
            here = df[df.domain == domain]
            save_figure(plot_diagnostics(here), out / f"diagnostics_{domain}")
            figures.append(f"diagnostics_{domain}")
            with_se = here[here.base_variant != "rlfd"]
            if not with_se.empty and len(discriminator):
                fig = plot_diagnostics(
                    with_se, smooth=10, panels=DISCRIMINATOR_PANELS, title="Discriminator"
                )
                save_figure(fig, out / f"discriminator_{domain}")
                figures.append(f"discriminator_{domain}")
    from serlfd_cli.studies.provenance import preregistration
    from serlfd_cli.studies.run import machines

    entries = ledger_for(study, results).entries()
    evals = eval_table(study, entries) if study.eval_episodes else None
    if evals is not None:
        evals.to_csv(out / "eval_scores.csv", index=False, float_format="%.4f")
    text = markdown(
        study,
        arms,
        comps,
        screen,
        machines(entries),
        preregistration(study.name, entries),
        evals,
        elsewhere := settled_elsewhere(study, comps, results),
    )
    if figures:
        text += "\n## Figures\n\n" + "".join(f"![{f}]({f}.png)\n\n" for f in figures)
    explanation_figures(study, results)
    explain = sorted(p.name for p in out.glob("explain_*.png"))
    if explain:
        text += "Explanation figures (drawn from the MLflow store's recordings):\n\n"
        text += "".join(f"- [{p}]({p})\n" for p in explain)
    notes = out / "notes.md"
    if notes.is_file():
        text += "\n" + notes.read_text(encoding="utf-8")
    (out / "README.md").write_text(text, encoding="utf-8")
    lines = [
        f"{study.name}: {len(df.groupby(['domain', 'agent', 'variant', 'seed'])) if len(df) else 0} runs -> {out}"
    ]
    for r, by in zip(comps.itertuples(index=False), elsewhere, strict=True):
        d = metric_digits(r.domain, r.metric)
        lines.append(
            f"  {r.domain}/{r.agent} {r.arm_a} - {r.arm_b} ({r.seeds}, n {r.n_a} v {r.n_b}): "
            f"{_signed(r.diff, d)} [{_signed(r.ci_low, d)}, {_signed(r.ci_high, d)}] p {_p(r.p)}: "
            f"{r.verdict}" + (f" (settled by {by})" if by else "")
        )
    return lines


def settled_elsewhere(study: Study, comps: pd.DataFrame, results: Path) -> list[str]:
    """For each comparison row of ``study``, the later studies that settle it in its place (as
    ``superseded_by`` decides for the claims table: one that supersedes ``study``, or one that
    reuses its runs with at least as many seeds in both arms), each with its ledger's seed
    counts: ``"push-simple-td3 (6 v 6)"``; "" where none does."""
    later = [t for t in list_studies() if study.name in (*t.supersedes, *t.reuse)]
    counts = {}
    for t in later:
        entries = ledger_for(t, results).entries()
        counts[t.name] = {}
        for cell in entries:
            key = (cell.panel, cell.arm)
            counts[t.name][key] = counts[t.name].get(key, 0) + 1
    out = []
    for r in comps.itertuples(index=False):
        panel = f"{r.domain}/{r.agent}"
        by = []
        for t in later:
            if panel not in t.panels or not any(
                (c.a, c.b) == (r.arm_a, r.arm_b) for c in t.comparisons
            ):
                continue
            n_a = counts[t.name].get((panel, r.arm_a), 0)
            n_b = counts[t.name].get((panel, r.arm_b), 0)
            more = min(n_a, n_b) > 0 and n_a >= r.n_a and n_b >= r.n_b
            if study.name in t.supersedes or more:
                by.append(f"{t.name} ({n_a} v {n_b})")
        out.append(", ".join(by))
    return out


def superseded_by(table: pd.DataFrame, studies: list[Study]) -> list[str]:
    """For each claims row, the studies that settle the same comparison (claim, panel, arms and
    statistic) in its place, comma-joined ("" if none): one that names the row's study in
    ``supersedes``, or one that reuses its runs and has at least as many seeds in both arms."""
    key = ["claim", "domain", "agent", "arm_a", "arm_b", "metric"]
    later = {s.name: s for s in studies}
    seeds_of = {  # study -> comparison -> (n_a, n_b)
        name: {
            tuple(r[:-2]): tuple(r[-2:])
            for r in group[[*key, "n_a", "n_b"]].itertuples(index=False)
        }
        for name, group in table.groupby("study")
    }
    out = []
    for row in table.itertuples(index=False):
        mine = tuple(getattr(row, k) for k in key)
        by = []
        for name, study in later.items():
            theirs = seeds_of.get(name, {}).get(mine)
            if name == row.study or theirs is None:
                continue
            more = theirs[0] >= row.n_a and theirs[1] >= row.n_b
            if row.study in study.supersedes or (row.study in study.reuse and more):
                by.append(name)
        out.append(",".join(sorted(by)))
    return out


def write_claims(results: Path = Path("results")) -> Path:
    """``results/claims.csv``: every study's claim rows (comparisons with a claim, planned seeds)."""
    frames = []
    for study in list_studies():
        path = Path(results) / study.name / "comparisons.csv"
        if not path.is_file():
            continue
        try:
            comps = pd.read_csv(path)
        except pd.errors.EmptyDataError:  # a study with no comparisons (a search)
            continue
        if "claim" not in comps:
            continue
        comps = comps[comps.claim.notna()].copy()
        comps["study"] = study.name
        frames.append(comps)
    table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if not len(table):  # no study here with a claim row (only the smoke study, say)
        table = pd.DataFrame(columns=CLAIM_COLUMNS)
    else:
        table["claim"] = table.claim.map(_claim)
        nothing = (table.n_a == 0) & (table.n_b == 0)
        table.loc[nothing, "verdict"] = "not run"  # a planned comparison with no run on either side
        table["superseded_by"] = superseded_by(table, list_studies())
        # the paper's claims in order, then claims of ours (precision); a stable sort
        rank = table.claim.map(lambda c: (0, int(c), "") if c.isdigit() else (1, 0, c))
        table = table.iloc[sorted(range(len(table)), key=lambda i: rank.iloc[i])]
    path = Path(results) / "claims.csv"
    table[CLAIM_COLUMNS].to_csv(path, index=False, float_format="%.4f")
    return path
