"""``make reproduce-paper``: the paper's claims as studies, then their reports and the claims table.

Profiles (``PROFILE=...``):

- ``quick`` (default): claim 1 on Robot-Push-Simple, the arms TD3fD, TD3fD+SE with the paper's
  logit and with the r-free one, 3 seeds, 1,000 episodes: 9 runs, about 80 minutes on 2 idle
  cores (about 16 minutes a run, two at a time);
- ``paper``: every study in ``studies/`` (every claim, every arm), in the order of ``PAPER``;
- ``smoke``: the ``smoke`` study (2-episode runs), a check of the pipeline in about a minute.

Runs already in a study's ledger are never trained again: on a checkout with the committed
ledgers, ``quick`` only rebuilds the reports. To retrain from nothing, give another results
folder (``make reproduce-paper RESULTS=/tmp/fresh``) and compare its tables with the committed
ones: the same seed on the same machine gives the same numbers.
"""

from __future__ import annotations

import math
import os
import platform
import subprocess
import time
from pathlib import Path

import pandas as pd

from serlfd_cli.studies.schema import list_studies

QUICK = [("claim1", {"panels": ["robot-push-simple/td3"], "arms": ["rlfd", "se", "se-rfree"]})]
# Every study, the claims first; a session that stops part way leaves the claims' runs done.
PAPER = [
    "claim1",
    "push-simple-td3",
    "claim4-baseline-form",
    "push-td3-3000",
    "claim3-sac",
    "claim3-sac-rfree",
    "claim5-pacman",
    "claim1-search",
]
PROFILES = ("smoke", "quick", "paper")


def selection(profile: str) -> list[tuple[str, dict]]:
    if profile == "smoke":
        return [("smoke", {})]
    if profile == "quick":
        return QUICK
    known = [s.name for s in list_studies()]
    return [(n, {}) for n in PAPER if n in known] + [
        (n, {}) for n in known if n not in PAPER and n != "smoke"
    ]


def reproduce(
    profile: str = "quick",
    results: Path = Path("results"),
    workers: int | None = None,
    say=print,
    report_only: bool = False,
) -> Path:
    """Run the profile's studies, report each, write ``claims.csv`` and ``README.md``;
    ``report_only``: rebuild the pages from the ledgers and train nothing."""
    from serlfd_cli.grid.progress import GridProgress
    from serlfd_cli.studies.report import report, write_claims
    from serlfd_cli.studies.run import run_study

    t0 = time.perf_counter()
    command = "make reproduce-paper" + ("" if profile == "quick" else f" PROFILE={profile}")
    for name, only in [] if report_only else selection(profile):
        say(f"== study {name}" + (f" ({only})" if only else ""))
        run_study(
            name,
            results,
            workers,
            arms=only.get("arms"),
            panels=only.get("panels"),
            progress=GridProgress(title=f"study {name}"),
            command=command,
            say=say,
        )
    for name, _ in selection("paper" if report_only else profile):
        for line in report(name, results):
            say(line)
    write_claims(results)
    from serlfd_cli.studies.fig3 import write_fig3

    say(f"Fig. 3: {write_fig3(results)}")
    wall = time.perf_counter() - t0
    path = write_readme(results, profile, command, wall)
    say(f"reproduce-paper done in {wall / 60:.1f} min; see {path}")
    return path


def _num(value: float, fmt: str = "{:.1f}") -> str:
    return (
        "–"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else fmt.format(value)
    )


def claims_markdown(claims: pd.DataFrame, superseded: bool = False) -> list[str]:
    """The claims table: one row per claim, panel and comparison; ``superseded``: the rows that
    a later study settles instead (``superseded_by``), else the others."""
    from serlfd_cli.plots.data import domain_title, variant_label
    from serlfd_cli.studies.report import metric_digits

    if "superseded_by" in claims:
        later = claims.superseded_by.fillna("").astype(str) != ""
        claims = claims[later if superseded else ~later]
    elif superseded:
        claims = claims.iloc[:0]
    if not len(claims):
        return [] if superseded else ["(every row is settled by a later study: see below)"]
    lines = [
        "| claim | panel | a − b | paper (a / b) | ours (a / b) | n | difference [Welch 95% CI] | p | p (Holm) | p (rank) | verdict | study |",
        "|---|---|---|--:|--:|--:|--:|--:|--:|--:|---|---|",
    ]
    for r in claims.itertuples(index=False):
        label_a, label_b = variant_label(r.arm_a, r.agent), variant_label(r.arm_b, r.agent)
        paper = f"{_num(r.paper_a, '~{:g}')} / {_num(r.paper_b, '~{:g}')}"
        d = metric_digits(r.domain, r.metric)
        plain, signed = f"{{:.{d}f}}", f"{{:+.{d}f}}"
        ours = f"{_num(r.mean_a, plain)} / {_num(r.mean_b, plain)}"
        diff = f"{_num(r.diff, signed)} [{_num(r.ci_low, signed)}, {_num(r.ci_high, signed)}]"
        what = "" if r.metric == "final_score" else f" ({r.metric.replace('_', ' ')})"
        lines.append(
            f"| {r.claim}{what} | {domain_title(r.domain)} {r.agent.upper()}, {_budget(r)} | "
            f"{label_a} − {label_b} | {paper} | {ours} | {r.n_a} v {r.n_b} | {diff} | "
            f"{_num(r.p, '{:.3f}')} | {_num(getattr(r, 'p_holm', math.nan), '{:.3f}')} | "
            f"{_num(getattr(r, 'p_rank', math.nan), '{:.3f}')} | **{r.verdict}** | "
            f"[`{r.study}`]({r.study}/README.md)"
            + (f" (see {_links(r.superseded_by)})" if superseded else "")
            + " |"
        )
    return lines


def _budget(row) -> str:
    """The episode the comparison is read at, or the study's planned budget while it has no runs."""
    if not math.isnan(row.episodes):
        return f"{int(row.episodes)} ep."
    planned = getattr(row, "budget", math.nan)
    return "– ep." if math.isnan(planned) else f"{int(planned)} ep. planned"


def _links(names: str) -> str:
    return ", ".join(f"[`{n}`]({n}/README.md)" for n in names.split(","))


def write_readme(results: Path, profile: str, command: str, wall: float) -> Path:
    """``results/README.md``: the claims table first, then every study and the benchmark."""
    import torch

    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    claims_path = results / "claims.csv"
    claims = pd.read_csv(claims_path) if claims_path.is_file() else pd.DataFrame()
    lines = [
        "# Results: the paper's claims, checked",
        "",
        "Each row compares two arms of a study (`studies/<name>.yaml`) at its final episode: the",
        "paper's numbers read off its Fig. 3, ours (mean over seeds), n seeds each, the difference",
        "with Welch's 95% interval and p, and the verdict of the study's rule (**holds**: the",
        "interval lies above 0; **fails**: it lies below the smallest gain that counts;",
        "**undecided** otherwise, or too few seeds; **not run**: no run on either side). Beside",
        "the rule's p, for robustness only: Holm's adjustment over the study's comparisons and the",
        "exact Mann-Whitney rank p. Whether each study's plan predates its runs is computed from",
        "git on its page. `claims.csv` has every column; [`fig3.png`](fig3.png) is the paper's",
        "Fig. 3 from the same ledgers.",
        "",
        *(claims_markdown(claims) if len(claims) else ["(no study has finished runs yet)"]),
        "",
        "Legend: `se` is the SE-Net with the paper's logit (r inside the discriminator, Eq. 3 and",
        "5); `se-rfree` takes r out of the logit (the r-free logit; see the top-level README).",
        "",
    ]
    earlier = claims_markdown(claims, superseded=True) if len(claims) else []
    if earlier:
        lines += [
            "### Rows settled by a later study",
            "",
            "The same comparisons in an earlier study with fewer seeds or a shorter budget. The",
            "study named at the end of a row reuses its runs or replaces its plan, and its row",
            "above is the verdict.",
            "",
            *earlier,
            "",
        ]
    lines += [
        "## Studies",
        "",
    ]
    for study in list_studies():
        folder = results / study.name
        if (folder / "README.md").is_file():
            n = len(list((folder / "ledger").glob("*.json")))
            lines.append(
                f"- [`{study.name}`]({study.name}/README.md): {study.question} "
                f"({n} of {len(study.cells)} runs in its ledger)"
            )
    lines += [
        "",
        f"Made by `{command}` at commit `{commit}` in {wall / 60:.1f} min on {platform.machine()}, "
        f"{os.cpu_count()} cores, torch {torch.__version__}, CPU only. The ledgers "
        "(`<study>/ledger/`) hold every run episode by episode; `serlfd study report NAME` "
        "rebuilds a study's tables and figures from them with no MLflow store.",
        "",
    ]
    if (results / "BENCH.md").exists():
        lines += [
            "## Benchmark",
            "",
            "[`BENCH.md`](BENCH.md): what `make bench` measured (`bench.json`) and what each gap to",
            "its target is made of.",
            "",
        ]
    lines += [
        "The MLflow store (`mlflow.db`), the run folders (checkpoints, Rerun recordings) and the",
        "artifacts stay out of git; `serlfd runs` lists them on the machine that made them.",
    ]
    path = results / "README.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
