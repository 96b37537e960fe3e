"""Per-episode histories of tracked runs, read back from MLflow, and the helpers the figures share.

Where the runs are (written by the trainer through ``serlfd_cli.tracking.mlflow.MlflowTracker``;
the tag names are the constants of ``serlfd_cli.tracking``):

- one experiment per panel, named ``"<domain>/<agent>"`` (e.g. ``"robot-push/td3"``);
- one run per seed, tagged ``serlfd.kind = "seed"`` (``KIND_TAG == KIND_SEED``) and
  ``serlfd.domain``, ``serlfd.agent``, ``serlfd.variant``, ``serlfd.seed``, ``serlfd.profile``
  (``DOMAIN_TAG`` ... ``PROFILE_TAG``);
- per-episode metrics ``score``, ``score_100``, ``success`` and ``success_rate_100`` with
  ``step = episode``, and the diagnostics of ``DIAGNOSTIC_METRICS`` where logged.

The ``variant`` column is the run's *label* (``serlfd.label``: the variant's name, or the name
of a configuration of it such as ``se-frozen``), so figures and tables group by it;
``base_variant`` is the variant itself.

Only seed runs are read: parent runs (``serlfd.kind = "parent"``: an ablation, a group of seeds,
the ``figures`` run of ``serlfd plot``), runs without a ``serlfd.kind`` tag (not made by serlfd)
and seed runs without a ``serlfd.seed`` tag are skipped; so are runs that did not finish, unless
``include_running=True``. The profile filter is the search filter
``tags.`serlfd.profile` = '<profile>'`` (MLflow wants a dotted tag key in backquotes).

This module imports mlflow only inside ``load_histories`` (it takes seconds to import).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from serlfd_cli.errors import SerlfdError
from serlfd_cli.tracking import (
    AGENT_TAG,
    DOMAIN_TAG,
    KIND_SEED,
    KIND_TAG,
    LABEL_TAG,
    PROFILE_TAG,
    SEED_TAG,
    VARIANT_TAG,
)

METRICS: tuple[str, ...] = ("score", "score_100", "success", "success_rate_100")
# The discriminator's guards on its training batch (issue 16): what a blown-up one looks like.
DISCRIMINATOR_METRICS: tuple[str, ...] = (
    "se_loss",
    "se_logit_success",
    "se_logit_failure",
    "se_logit_large_share",
    "se_log_q_min",
    "se_log_q_max",
)
# The SE-Net's diagnostics and the outcome rates beside the success rate (``serlfd plot
# diagnostics``); read too, NaN where a run did not log them.
DIAGNOSTIC_METRICS: tuple[str, ...] = (
    "one_object",
    "one_object_rate_100",
    "se_heldout_loss",
    "se_heldout_auc",
    "se_heldout_acc",
    "se_heldout_acc_success",
    "se_heldout_acc_failure",
    "se_delta_h_success",
    "se_delta_h_failure",
    "se_logit_r_success",
    "se_logit_r_failure",
    "shaping_success",
    "shaping_failure",
    "shaping_batch",
    "se_u_abs_mean",
    "se_u_abs_max",
    "se_explanation_accuracy",
    "se_explanation_accuracy_abs",
    *DISCRIMINATOR_METRICS,
)
# The agent's own learning (the means of an episode's updates) and the episode's length: what
# `serlfd study verify` compares besides the score, so that a TD3fD arm is checked too.
AGENT_METRICS: tuple[str, ...] = (
    "length",
    "env_steps",
    "critic_loss",
    "actor_loss",
    "q",
    "q1",
    "margin_loss",
    "entropy",
    "alpha",
)
ALL_METRICS: tuple[str, ...] = METRICS + DIAGNOSTIC_METRICS + AGENT_METRICS
HISTORY_COLUMNS: list[str] = [
    "domain",
    "agent",
    "variant",
    "base_variant",
    "seed",
    "profile",
    "run_id",
    "episode",
    *ALL_METRICS,
]
GROUP_KEYS: list[str] = ["domain", "agent", "variant"]


def panel_order() -> list[tuple[str, str]]:
    """The paper's panels in its Fig. 3 reading order: by agent, then by domain."""
    from serlfd_cli.agents import AGENTS
    from serlfd_cli.envs import DOMAINS

    return [(d, a) for a in AGENTS for d, spec in DOMAINS.items() if a in spec.paper_panels]


def domain_title(domain: str) -> str:
    """``robot-push`` -> ``Robot-Push``; an unregistered name as it is."""
    from serlfd_cli.envs import DOMAINS

    return DOMAINS[domain].title if domain in DOMAINS else domain


def store_uri(tracking_uri: str | Path) -> str:
    """Accept a URI, or a bare path to an SQLite file (``mlflow.db``); refuse a missing SQLite file
    (MLflow would silently create an empty store and we would report "no runs")."""
    from serlfd_cli.tracking.mlflow import sqlite_path

    uri = str(tracking_uri)
    if "://" not in uri and uri.endswith((".db", ".sqlite")):
        uri = f"sqlite:///{Path(uri).expanduser().resolve()}"
    db = sqlite_path(uri)
    if db is not None and not db.is_file():
        raise SerlfdError("tracking store not found", path=db)
    return uri


def _quoted(value: str, field: str) -> str:
    """``'value'`` for an MLflow search filter; quotes and backslashes are refused."""
    text = str(value)
    if any(c in text for c in "'\"\\"):
        raise SerlfdError(f"value {text!r} may not contain quotes or backslashes", field=field)
    return f"'{text}'"


def load_histories(
    tracking_uri: str | Path,
    experiments: Iterable[str] | None = None,
    profile: str | None = None,
    include_running: bool = False,
) -> pd.DataFrame:
    """Every tracked seed's per-episode metrics as one long DataFrame (one row per run and episode).

    Args:
        tracking_uri: an MLflow tracking URI (``sqlite:///mlflow.db``, ``file:./mlruns``, ...) or a
            path to an SQLite file.
        experiments: experiment names (``"robot-push/td3"``); None means every experiment whose
            name has the ``"<domain>/<agent>"`` form. A named experiment that does not exist is an
            error.
        profile: keep only runs whose ``serlfd.profile`` tag is this (``smoke``, ``paper``, ...);
            None keeps all.
        include_running: also read runs that are not ``FINISHED`` (running, failed, killed).

    Returns:
        columns ``HISTORY_COLUMNS`` = [domain, agent, variant, seed, profile, run_id, episode,
        score, score_100, success, success_rate_100]; ``seed`` and ``episode`` are integers; a
        metric a run did not log at some episode is NaN. Sorted by domain, agent, variant, seed,
        episode. Empty (with these columns) when nothing matches.
    """
    from mlflow.entities import ViewType

    from serlfd_cli.tracking.mlflow import open_client, with_retry

    uri = store_uri(tracking_uri)
    client = open_client(uri)
    from serlfd_cli.tracking.lookup import all_experiments

    known = {e.name: e for e in all_experiments(client)}
    if experiments is None:
        chosen = [e for name, e in sorted(known.items()) if "/" in name]
    else:
        names = list(experiments)
        missing = [n for n in names if n not in known]
        if missing:
            have = ", ".join(sorted(n for n in known if "/" in n)) or "none"
            raise SerlfdError(
                f"no experiment named {', '.join(map(repr, missing))}; tracked: {have}",
                field="experiments",
            )
        chosen = [known[n] for n in names]
    if not chosen:
        return pd.DataFrame({c: pd.Series(dtype=_dtype(c)) for c in HISTORY_COLUMNS})

    filters = [f"tags.`{KIND_TAG}` = {_quoted(KIND_SEED, KIND_TAG)}"]
    if not include_running:
        filters.append("attributes.status = 'FINISHED'")
    if profile is not None:
        filters.append(f"tags.`{PROFILE_TAG}` = {_quoted(profile, 'profile')}")
    ids = [e.experiment_id for e in chosen]
    runs = []
    for start in range(0, len(ids), 100):  # search_runs takes at most 100 experiments
        token = None
        while True:
            page = with_retry(
                client.search_runs,
                ids[start : start + 100],
                filter_string=" and ".join(filters),
                run_view_type=ViewType.ACTIVE_ONLY,
                max_results=1000,
                page_token=token,
            )
            runs.extend(page)
            token = page.token
            if not token:
                break

    frames = []
    for run in runs:
        tags = run.data.tags
        if tags.get(KIND_TAG) != KIND_SEED or SEED_TAG not in tags:
            continue
        frame = run_history(client, run)
        if frame is not None:
            frames.append(frame)
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype=_dtype(c)) for c in HISTORY_COLUMNS})
    df = pd.concat(frames, ignore_index=True)
    return df.sort_values(["domain", "agent", "variant", "seed", "run_id", "episode"]).reset_index(
        drop=True
    )[HISTORY_COLUMNS]


def _dtype(column: str) -> str:
    if column in ("seed", "episode"):
        return "int64"
    if column in ALL_METRICS:
        return "float64"
    return "object"


def run_history(client, run) -> pd.DataFrame | None:
    from serlfd_cli.tracking.mlflow import with_retry

    tags = run.data.tags
    run_id = run.info.run_id
    exp_domain = exp_agent = ""
    try:
        seed = int(tags[SEED_TAG])
    except ValueError:
        raise SerlfdError(
            f"run {run_id}: tag value {tags[SEED_TAG]!r} is not an integer", field=SEED_TAG
        ) from None
    series = {}
    for key in ALL_METRICS:
        history = with_retry(client.get_metric_history, run_id, key)
        if not history:
            continue
        # A step logged twice (a resumed run) keeps its latest value.
        history = sorted(history, key=lambda m: (m.step, m.timestamp))
        series[key] = pd.Series({int(m.step): float(m.value) for m in history}, dtype="float64")
    if not series:
        return None
    frame = pd.DataFrame(series).sort_index()
    frame.index.name = "episode"
    frame = frame.reindex(columns=list(ALL_METRICS)).reset_index()
    domain, agent = tags.get(DOMAIN_TAG), tags.get(AGENT_TAG)
    if domain is None or agent is None:  # fall back on the experiment name "<domain>/<agent>"
        exp = with_retry(client.get_experiment, run.info.experiment_id).name
        exp_domain, _, exp_agent = exp.partition("/")
    frame.insert(0, "run_id", run_id)
    frame.insert(0, "profile", tags.get(PROFILE_TAG, ""))
    frame.insert(0, "seed", seed)
    frame.insert(0, "base_variant", tags.get(VARIANT_TAG, ""))
    frame.insert(0, "variant", tags.get(LABEL_TAG) or tags.get(VARIANT_TAG, ""))
    frame.insert(0, "agent", agent if agent is not None else exp_agent)
    frame.insert(0, "domain", domain if domain is not None else exp_domain)
    frame["episode"] = frame["episode"].astype("int64")
    return frame


# --- shared by curves and table ------------------------------------------------------------------


def aligned(group: pd.DataFrame, column: str = "score_100") -> pd.DataFrame:
    """One group's ``column`` as an (episode x run_id) table holding only the episodes that every
    run reached (and logged): curves of different lengths are cut to the shortest.

    Each run is one sample (normally one seed); filter by profile first so that a seed tracked
    under two profiles is not counted twice.
    """
    wide = group.pivot_table(index="episode", columns="run_id", values=column, aggfunc="last")
    wide = wide.reindex(columns=sorted(group["run_id"].unique()))
    return wide.dropna(how="any").sort_index()


def panel_keys(df: pd.DataFrame) -> list[tuple[str, str]]:
    """The (domain, agent) pairs in df, in the paper's order; unknown pairs after, sorted."""
    present = {tuple(k) for k in df[["domain", "agent"]].drop_duplicates().itertuples(index=False)}
    ordered = [k for k in panel_order() if k in present]
    return ordered + sorted(present - set(ordered))


def variant_keys(names: Iterable[str]) -> list[str]:
    """Variant names in the order of ``VARIANTS`` (the paper's legend order); unknown ones after."""
    from serlfd_cli.variants import VARIANTS

    names = set(names)
    return [v for v in VARIANTS if v in names] + sorted(names - set(VARIANTS))


def variant_label(variant: str, agent: str) -> str:
    """Legend label, e.g. ``TD3fD+SE`` or ``SA-GAN-GCL+TD3``; the raw name for unknown variants."""
    from serlfd_cli.variants import VARIANTS

    v = VARIANTS.get(variant)
    if v is None:
        return variant
    if hasattr(v, "label_for"):
        return v.label_for(agent)
    return v.label(agent) if callable(v.label) else str(v.label)


def variant_colour(variant: str) -> str | None:
    from serlfd_cli.variants import VARIANTS

    v = VARIANTS.get(variant)
    return None if v is None else v.colour


def label_colours(labels: Iterable[str], bases: dict[str, str] | None = None) -> dict[str, str]:
    """One distinct colour per group label of a panel.

    A label that is a variant's name takes that variant's colour. Every other label (a
    configuration such as ``se-literal``) takes its base variant's colour when no group of the
    panel has it yet, else the first tab10 colour not close to one in use, so no two groups of a
    figure share a colour and a variant keeps its paper colour wherever it is drawn.
    """
    from matplotlib import colormaps
    from matplotlib.colors import to_hex, to_rgba

    labels = list(dict.fromkeys(labels))
    bases = bases or {}
    used: list[np.ndarray] = []
    colours: dict[str, str] = {}

    def take(label: str, colour: str) -> None:
        colours[label] = colour
        used.append(np.array(to_rgba(colour)[:3]))

    def far(colour: str, min_distance: float = 0.45) -> bool:
        rgb = np.array(to_rgba(colour)[:3])
        return all(np.linalg.norm(rgb - u) >= min_distance for u in used)

    for label in labels:  # the variants themselves first: they keep the paper's colours
        if (colour := variant_colour(label)) is not None and far(colour, 1e-6):
            take(label, colour)
    tab10 = [to_hex(c) for c in colormaps["tab10"].colors]
    for i, label in enumerate(lb for lb in labels if lb not in colours):
        base = variant_colour(bases.get(label, "")) if bases.get(label) else None
        if base is not None and far(base, 1e-6):
            take(label, base)
            continue
        free = [c for c in tab10 if far(c, 1e-6)]
        take(label, ([c for c in free if far(c)] or free or [tab10[i % len(tab10)]])[0])
    return colours


def agent_title(agent: str) -> str:
    """``td3`` -> ``TD3fD`` (the RLfD agent's name in the paper)."""
    from serlfd_cli.agents import AGENTS

    spec = AGENTS.get(agent.lower())
    return spec.title if spec is not None else f"{agent.upper()}fD"


def panel_title(domain: str, agent: str) -> str:
    """``Robot-Push-Simple (TD3fD)``."""
    return f"{domain_title(domain)} ({agent_title(agent)})"


def require_columns(df: pd.DataFrame, columns: Iterable[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise SerlfdError(f"{what}: history table lacks columns {missing}", field="histories")
    if df.empty:
        raise SerlfdError(f"{what}: no tracked runs to use (is the profile or experiment right?)")


__all__ = [
    "HISTORY_COLUMNS",
    "METRICS",
    "panel_order",
    "domain_title",
    "aligned",
    "load_histories",
    "panel_keys",
    "panel_title",
    "store_uri",
    "label_colours",
    "variant_colour",
    "variant_keys",
    "variant_label",
]
