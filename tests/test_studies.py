"""Studies: the file's schema and its errors, the ledger (resume, merge, refusals, a kill
mid-write), the statistics against hand-checked values, and a real study run on the smoke
profile."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import mpmath
import numpy as np
import pandas as pd
import pytest

from serlfd_cli.errors import SerlfdError
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.studies import stats
from serlfd_cli.studies.ledger import Entry, Ledger, history_bytes, stem
from serlfd_cli.studies.schema import STUDIES_DIR, Cell, Rule, list_studies, load_study
from serlfd_cli.variants import for_variant, get_variant

STUDY = """\
name: tiny
claim: 1
question: does the pipeline work?
written: "2026-12-18"
profile: smoke
seeds: [1, 2]
panels: [robot-push-simple/td3]
arms:
  - {label: rlfd, variant: rlfd, about: TD3fD}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE, r-free logit"}
comparisons:
  - {a: se-rfree, b: rlfd}
rule: {min_seeds: 2}
"""


def write_study(folder: Path, text: str = STUDY, name: str = "tiny") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return path


# --- the schema --------------------------------------------------------------------------------


def test_the_shipped_studies_load_and_their_labels_are_unique():
    studies = {s.name: s for s in list_studies(STUDIES_DIR)}
    assert {"claim1", "claim3-sac"} <= set(studies)
    for study in studies.values():
        assert len({a.label for a in study.arms}) == len(study.arms)
        assert study.cells and all(study.recipe(c).digest() for c in study.cells[:2])


@pytest.mark.parametrize(
    "change, field, words",
    [
        (("rule: {min_seeds: 2}", "rule: {min_seeds: 2, levle: 0.1}"), "rule.levle", "Extra"),
        (("variant: rlfd,", "variant: rlfd-x,"), "arms.0.variant", "unknown variant"),
        (("[robot-push-simple/td3]", "[robot-push-simple/td9]"), "panels", "unknown agent"),
        (("label: se-rfree,", "label: rlfd,"), None, "unique"),
        (("{a: se-rfree, b: rlfd}", "{a: se, b: rlfd}"), None, "no arm labelled 'se'"),
        (("label: rlfd,", "label: Rl/fd,"), "arms.0.label", "lower case"),
        (("seeds: [1, 2]", "seeds: [1, 1]"), "seeds", "distinct"),
        (("name: tiny", "name: other"), "name", "file's name"),
        (("about: TD3fD}", "about: TD3fD, set: [train.batch_size=abc]}"), "arms.0.set", "integer"),
        (("about: TD3fD}", "about: TD3fD, set: [train.nope=1]}"), "arms.0.set", "train.nope"),
    ],
)
def test_a_bad_study_names_the_file_and_the_field(tmp_path, change, field, words):
    path = write_study(tmp_path, STUDY.replace(*change))
    with pytest.raises(SerlfdError) as err:
        load_study(path)
    assert err.value.path == str(path)
    if field is not None:
        assert err.value.field.startswith(field)
    assert words in err.value.line()
    assert "\n" not in err.value.line()


def test_cells_go_seed_by_seed_and_recipes_are_the_variants(tmp_path):
    study = load_study(write_study(tmp_path))
    assert [str(c) for c in study.cells] == [
        "robot-push-simple/td3 rlfd seed 1",
        "robot-push-simple/td3 se-rfree seed 1",
        "robot-push-simple/td3 rlfd seed 2",
        "robot-push-simple/td3 se-rfree seed 2",
    ]
    recipe = study.recipe(Cell("robot-push-simple/td3", "se-rfree", 1))
    assert recipe.senet.reward_weight == 0.0
    by_set = load_recipe(
        recipe_path("robot-push-simple", "td3"), "smoke", ["senet.reward_weight=0"]
    )
    assert recipe.digest() == by_set.digest()  # the named logit is the old override, same digest


def test_the_logit_is_a_named_choice_and_labels_cannot_collide():
    path = recipe_path("robot-push-simple", "td3")
    named = load_recipe(path, "smoke", ["senet.reward_weight=r-free"])
    assert named.senet.reward_weight == 0.0
    assert load_recipe(path, "smoke", ["senet.reward_weight=paper"]).senet.reward_weight == 1.0
    literal = load_recipe(path, "smoke")
    assert for_variant(literal, get_variant("se-rfree")).senet.reward_weight == 0.0
    assert for_variant(named, get_variant("se-rfree")) is named
    with pytest.raises(SerlfdError, match="give the runs a --label"):
        for_variant(named, get_variant("se"))  # r-free under the paper logit's name
    assert for_variant(named, get_variant("se"), label="se-r0") is named
    assert get_variant("se").label_for("td3") == "TD3fD+SE (paper logit)"
    assert get_variant("se-rfree").label_for("sac") == "SACfD+SE (r-free logit)"


# --- the statistics, against hand-checked values ---------------------------------------------


def _welch_reference(a, b, level=0.05):
    """Welch's t interval and p computed in mpmath from the formulas."""
    mpmath.mp.dps = 30
    a, b = [mpmath.mpf(x) for x in a], [mpmath.mpf(x) for x in b]
    na, nb = len(a), len(b)
    ma, mb = sum(a) / na, sum(b) / nb
    va = sum((x - ma) ** 2 for x in a) / (na - 1)
    vb = sum((x - mb) ** 2 for x in b) / (nb - 1)
    se = mpmath.sqrt(va / na + vb / nb)
    df = (va / na + vb / nb) ** 2 / ((va / na) ** 2 / (na - 1) + (vb / nb) ** 2 / (nb - 1))
    t = (ma - mb) / se
    p = mpmath.betainc(df / 2, mpmath.mpf(1) / 2, 0, df / (df + t**2), regularized=True)

    def cdf(x):  # Student's t CDF for x > 0
        return 1 - mpmath.betainc(df / 2, 0.5, 0, df / (df + x**2), regularized=True) / 2

    q = mpmath.findroot(lambda x: cdf(x) - (1 - level / 2), 2)
    return float(ma - mb - q * se), float(ma - mb + q * se), float(p)


def test_welch_interval_and_p_match_the_formulas():
    a, b = [1.0, 2.0, 3.0, 4.0, 5.0], [2.0, 4.0, 6.0, 8.0, 10.0]
    low, high, p = stats.welch(np.array(a), np.array(b), 0.05)
    ref = _welch_reference(a, b)
    assert (low, high, p) == pytest.approx(ref, rel=1e-6)
    assert p == pytest.approx(0.1075, abs=1e-3)  # t = -1.897 on 5.88 degrees of freedom
    # claim 1's six numbers of 2026-12-15: the issue's [-2.2, 36.4], p about 0.07
    chosen, td3fd = [17.6164, 30.2155, 31.1628], [18.3439, 0.0012, 9.3815]
    low, high, p = stats.welch(np.array(chosen), np.array(td3fd), 0.05)
    assert (low, high, p) == pytest.approx(_welch_reference(chosen, td3fd), rel=1e-6)
    assert round(low, 1) == -2.2 and round(high, 1) == 36.4 and round(p, 2) == 0.07


def test_exact_permutation_p_counts_the_splits():
    # 3 against 3: 20 splits; the observed one and its mirror are the two most extreme
    assert stats.permutation_p(np.array([3.0, 4, 5]), np.array([0.0, 1, 2])) == pytest.approx(0.1)
    # 2 against 2 with a tie in the middle: |d| >= 2 in 4 of 6 splits
    assert stats.permutation_p(np.array([1.0, 4]), np.array([2.0, 3])) == pytest.approx(1.0)
    assert stats.permutation_p(np.array([3.0, 4]), np.array([1.0, 2])) == pytest.approx(2 / 6)


def test_probability_of_improvement_and_iqm():
    pi, low, high = stats.probability_of_improvement(np.array([3.0, 4, 5]), np.array([0.0, 1, 2]))
    assert (pi, low, high) == (1.0, 1.0, 1.0)
    pi, _, _ = stats.probability_of_improvement(np.array([1.0, 2]), np.array([1.0, 2]))
    assert pi == pytest.approx(0.5)  # ties count half: (0.5 + 0 + 1 + 0.5) / 4
    arm = stats.arm_stats(np.arange(1.0, 9.0))
    assert arm.iqm == pytest.approx(4.5)  # 2 trimmed from each end of 8: mean of 3, 4, 5, 6
    assert arm.n == 8 and arm.mean == 4.5 and arm.std == pytest.approx(np.std(range(8), ddof=1))
    three = stats.arm_stats(np.array([0.0, 3.0, 100.0]))
    assert three.iqm == pytest.approx(103 / 3)  # 3 seeds: nothing trimmed
    assert 0.0 <= three.iqm_low <= three.iqm <= three.iqm_high <= 100.0
    assert stats.arm_stats(np.array([0.0, 3.0, 100.0])) == three  # one seeded generator a call


def test_the_bootstraps_are_the_same_on_every_call_and_leave_numpys_generator_alone():
    """rliable draws its resamples from numpy's global generator whatever random_state it is
    given: unseeded, six seeds' IQM interval moved between two builds of the same ledger."""
    six, other = np.array([3.0, 1.3, 1.1, 31.7, 43.9, -0.5]), np.array([18.6, 8.8, 4.2, 0.5, 7.7])
    arms, improvements = set(), set()
    for seed in range(8):
        np.random.seed(seed)
        arms.add(stats.arm_stats(six))
        improvements.add(stats.probability_of_improvement(other, six))
        after = np.random.get_state()[1].copy()
        np.random.seed(seed)
        assert (np.random.get_state()[1] == after).all(), "the caller's generator is untouched"
    assert len(arms) == 1 and len(improvements) == 1, (arms, improvements)


@pytest.mark.parametrize(
    "n, low, high, p, diff, rule, verdict",
    [
        (3, 1.0, 30.0, 0.01, 15.0, Rule(), "holds"),
        (2, 1.0, 30.0, 0.01, 15.0, Rule(), "undecided"),  # too few seeds
        (3, -5.0, 8.0, 0.4, 1.0, Rule(), "fails"),  # a gain of 10 is ruled out
        (3, -5.0, 30.0, 0.3, 12.0, Rule(), "undecided"),
        (3, -1.0, 30.0, 0.04, 15.0, Rule(test="permutation"), "holds"),
        (3, -1.0, 30.0, 0.1, 15.0, Rule(test="permutation"), "undecided"),
        (6, 2.0, 9.0, 0.01, 5.0, Rule(min_seeds=6), "holds"),  # holds wins over fails
    ],
)
def test_the_rule_decides(n, low, high, p, diff, rule, verdict):
    assert stats.verdict(rule, n, n, low, high, p, diff) == verdict


# --- the ledger --------------------------------------------------------------------------------


def _history(seed: int, episodes: int = 5) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        {
            "episode": np.arange(1, episodes + 1),
            "score": rng.normal(size=episodes),
            "score_100": rng.normal(size=episodes),
            "se_loss": np.nan,  # an all-NaN column is left out
        }
    )


def _entry(arm="rlfd", seed=1, digest="d1", recipe=None) -> Entry:
    return Entry(
        panel="robot-push-simple/td3",
        arm=arm,
        seed=seed,
        variant="rlfd",
        digest=digest,
        recipe=recipe or {"train.episodes": 5, "train.batch_size": 64},
        episodes=5,
        history_sha256="",
    )


def test_ledger_round_trip_is_byte_stable(tmp_path):
    ledger = Ledger(tmp_path / "ledger")
    assert ledger.add(_entry(), _history(1))
    files = {p.name: p.read_bytes() for p in ledger.folder.iterdir()}
    assert not ledger.add(_entry(), _history(1))  # the same run again: nothing written
    assert {p.name: p.read_bytes() for p in ledger.folder.iterdir()} == files
    assert history_bytes(_history(1)) == history_bytes(_history(1))
    back = ledger.histories()
    assert list(back.columns[:6]) == [
        "domain",
        "agent",
        "variant",
        "base_variant",
        "seed",
        "run_id",
    ]
    assert "se_loss" not in back
    np.testing.assert_allclose(back.score_100, _history(1).score_100, rtol=1e-5)


def test_ledger_refuses_a_duplicate_run_and_a_digest_clash(tmp_path):
    ledger = Ledger(tmp_path / "ledger")
    ledger.add(_entry(), _history(1))
    with pytest.raises(SerlfdError, match="duplicate run"):
        ledger.add(_entry(), _history(2))
    with pytest.raises(SerlfdError, match="digest clash"):
        ledger.add(
            _entry(digest="d2", recipe={"train.episodes": 5, "train.batch_size": 32}), _history(1)
        )


def test_a_changed_recipe_is_refused_naming_the_arm_and_the_field(tmp_path):
    ledger = Ledger(tmp_path / "ledger")
    ledger.add(_entry(), _history(1))
    cell = Cell("robot-push-simple/td3", "rlfd", 1)
    assert ledger.check(cell, "d1", {}) is not None
    assert ledger.check(Cell("robot-push-simple/td3", "rlfd", 2), "dx", {}) is None
    with pytest.raises(SerlfdError) as err:
        ledger.check(cell, "d2", {"train.episodes": 5, "train.batch_size": 32})
    line = err.value.line()
    assert "arm 'rlfd'" in line and err.value.field == "train.batch_size" and "64 -> 32" in line


def test_a_tampered_history_is_refused(tmp_path):
    ledger = Ledger(tmp_path / "ledger")
    ledger.add(_entry(), _history(1))
    path = ledger.folder / f"{stem(Cell('robot-push-simple/td3', 'rlfd', 1))}.csv.gz"
    path.write_bytes(history_bytes(_history(9)))
    with pytest.raises(SerlfdError, match="SHA-256") as err:
        ledger.entries()
    assert err.value.path == str(path)


def test_ledgers_merge_by_union_and_a_clash_writes_nothing(tmp_path):
    mine, theirs = Ledger(tmp_path / "a"), Ledger(tmp_path / "b")
    mine.add(_entry(seed=1), _history(1))
    theirs.add(_entry(seed=1), _history(1))  # the same run, made twice: the same bytes
    theirs.add(_entry(seed=2), _history(2))
    assert mine.merge(theirs.folder) == (1, 1)
    assert sorted(c.seed for c in mine.entries()) == [1, 2]
    other = Ledger(tmp_path / "c")
    other.add(_entry(seed=3), _history(3))
    other.add(_entry(seed=2), _history(5))  # another history for seed 2
    before = sorted(p.name for p in mine.folder.iterdir())
    with pytest.raises(SerlfdError, match="duplicate run"):
        mine.merge(other.folder)
    assert sorted(p.name for p in mine.folder.iterdir()) == before  # seed 3 not written either


WRITER = """
import sys
import numpy as np, pandas as pd
from serlfd_cli.studies.ledger import Entry, Ledger
ledger = Ledger(sys.argv[1])
rng = np.random.default_rng(0)
print("ready", flush=True)
for seed in range(10_000):
    history = pd.DataFrame({"episode": np.arange(20_000), "score_100": rng.normal(size=20_000)})
    ledger.add(Entry(panel="robot-push/td3", arm="rlfd", seed=seed, variant="rlfd", digest="d",
                     recipe={}, episodes=20_000, history_sha256=""), history)
"""


@pytest.mark.parametrize("delay", [0.3, 0.9, 1.7])
def test_a_kill_during_ledger_writes_leaves_every_entry_whole(tmp_path, delay):
    folder = tmp_path / "ledger"
    writer = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(WRITER), str(folder)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert writer.stdout.readline().strip() == "ready"
    time.sleep(delay)
    os.kill(writer.pid, signal.SIGKILL)
    writer.wait()
    entries = Ledger(folder).entries()  # every entry's history has its hash, or this raises
    for entry in entries.values():
        assert len(Ledger(folder).history(entry)) == 20_000
    names = {p.name for p in folder.iterdir()} if folder.exists() else set()
    jsons = {n for n in names if n.endswith(".json")}
    assert len(jsons) == len(entries)


# --- a real study, end to end ------------------------------------------------------------------


def _serlfd(*args, env, cwd):
    return subprocess.run(
        [str(Path(sys.executable).with_name("serlfd")), *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=600,
    )


@pytest.mark.slow
def test_study_run_resumes_from_the_ledger_and_reports_without_a_store(tmp_path):
    studies, results = tmp_path / "studies", tmp_path / "results"
    asks_eval = "seeds: [5]\neval_episodes: 2"  # each run is evaluated as it lands
    write_study(studies, STUDY.replace("seeds: [1, 2]", asks_eval))
    env = os.environ | {"SERLFD_STUDIES": str(studies), "MPLBACKEND": "Agg"}
    first = _serlfd(
        "study", "run", "tiny", "--results", results, "--workers", "1", env=env, cwd=tmp_path
    )
    assert first.returncode == 0, first.stderr
    ledger = results / "tiny" / "ledger"
    files = {p.name: p.read_bytes() for p in ledger.iterdir()}
    assert len(files) == 4  # two runs, a history and an entry each
    entry = json.loads((ledger / "robot-push-simple__td3__se-rfree__seed5.json").read_text())
    assert entry["recipe"]["senet.reward_weight"] == 0.0 and entry["commit"] != "unknown"
    evaluated = entry["extra"]["eval"]
    assert evaluated["episodes"] == 2 and evaluated["seed"] == 100_005
    assert set(evaluated) == {"episodes", "seed", "score_mean", "score_std", "success_rate"}
    again = _serlfd("study", "run", "tiny", "--results", results, env=env, cwd=tmp_path)
    assert (
        again.returncode == 0 and "2 in the ledger" in again.stderr and "0 to run" in again.stderr
    )
    assert {p.name: p.read_bytes() for p in ledger.iterdir()} == files
    for path in results.glob("mlflow.db*"):  # a fresh checkout: the ledger, no store
        path.unlink()
    report = _serlfd("study", "report", "tiny", "--results", results, env=env, cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    scores = pd.read_csv(results / "tiny" / "final_scores.csv")
    assert scores.n.tolist() == [1, 1]
    claims = pd.read_csv(results / "claims.csv")
    assert list(claims.columns[:15]) == [
        "claim", "domain", "agent", "arm_a", "arm_b", "n_a", "n_b", "episodes",
        "diff", "ci_low", "ci_high", "p", "p_holm", "p_rank", "verdict",
    ]  # fmt: skip
    assert claims.verdict.tolist() == ["undecided"]  # one seed: no interval
    assert (results / "tiny" / "curves.png").is_file()
    evals = pd.read_csv(results / "tiny" / "eval_scores.csv")
    assert evals.n.tolist() == [1, 1]
    readme = (results / "tiny" / "README.md").read_text()
    assert "## Evaluation: the greedy policy, 2 episodes on fresh seeds" in readme
    # an eval record that is not numbers is refused in one line, naming the field
    crafted = ledger / "robot-push-simple__td3__se-rfree__seed5.json"
    crafted.write_text(json.dumps({**entry, "extra": {"eval": {**evaluated, "score_mean": "x"}}}))
    refused = _serlfd("study", "report", "tiny", "--results", results, env=env, cwd=tmp_path)
    assert refused.returncode == 2 and "extra.eval.score_mean" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    crafted.write_text(json.dumps(entry))
    # the study file changes a field: the ledger's runs are refused, naming the arm and field
    write_study(
        studies,
        STUDY.replace("seeds: [1, 2]", asks_eval).replace(
            "about: TD3fD}", "about: TD3fD, set: [train.batch_size=8]}"
        ),
    )
    changed = _serlfd("study", "run", "tiny", "--results", results, env=env, cwd=tmp_path)
    assert changed.returncode == 2
    assert "arm 'rlfd'" in changed.stderr and "train.batch_size" in changed.stderr
    assert len(changed.stderr.strip().splitlines()) == 1


def test_one_label_is_one_configuration_across_every_study():
    """A label names a method (a variant and its overrides) in every study and results table;
    the budget (profile, episodes) and the seeds are the study's own."""
    seen: dict[str, tuple[str, tuple[str, ...], str]] = {}
    for study in list_studies(STUDIES_DIR):
        for arm in study.arms:
            config = (arm.variant, tuple(sorted(arm.set)))
            first = seen.setdefault(arm.label, (*config, study.name))
            assert first[:2] == config, f"{arm.label}: {study.name} and {first[2]} differ"


def test_a_success_rule_compares_success_rates_not_scores(tmp_path):
    """final_success: each seed's success rate over its last 100 episodes, for arms whose rewards
    pay on different scales (issue 29's authors' reward)."""
    from serlfd_cli.studies.report import comparison_table

    text = STUDY.replace(
        "rule: {min_seeds: 2}", "rule: {min_seeds: 2, statistic: final_success, min_effect: 0.1}"
    )
    study = load_study(write_study(tmp_path, text))
    rows = []
    for label, score, rate in (
        ("se-rfree", 10.0, [0.5, 0.6, 0.55]),
        ("rlfd", 90.0, [0.1, 0.12, 0.08]),
    ):
        for seed, r in zip((1, 2, 3), rate, strict=True):
            rows.append(
                dict(
                    domain="robot-push-simple",
                    agent="td3",
                    variant=label,
                    seed=seed,
                    episode=5,
                    score_100=score + seed,
                    success_rate_100=r,
                )
            )
    table = comparison_table(study.model_copy(update={"seeds": [1, 2, 3]}), pd.DataFrame(rows))
    (row,) = table[table.seed_set == "planned"].itertuples()
    assert row.metric == "final_success" and row.mean_a == pytest.approx(0.55)
    assert (
        row.diff == pytest.approx(0.55 - 0.1) and row.verdict == "holds"
    )  # scores say the opposite


def test_reuse_and_supersedes_name_shipped_studies():
    studies = list_studies(STUDIES_DIR)
    names = {s.name for s in studies}
    for study in studies:
        assert set(study.reuse) | set(study.supersedes) <= names - {study.name}, study.name


def test_a_row_that_a_later_study_settles_moves_below_the_claims_table(tmp_path):
    """claim1's rows that push-simple-td3 (which reuses its runs) and push-td3-3000 (which
    supersedes its Robot-Push plan) settle are named as such, and listed apart."""
    from serlfd_cli.studies.paper import claims_markdown
    from serlfd_cli.studies.report import superseded_by

    def row(study, domain, a="se-rfree", claim="1", n=3):
        return dict(
            claim=claim, domain=domain, agent="td3", arm_a=a, arm_b="rlfd", metric="final_score",
            study=study, n_a=n, n_b=n, episodes=1000.0, diff=1.0, ci_low=-1.0, ci_high=3.0,
            p=0.5, verdict="undecided", mean_a=2.0, mean_b=1.0, paper_a=37.0, paper_b=1.0,
        )  # fmt: skip

    table = pd.DataFrame(
        [
            row("claim1", "robot-push-simple"),
            row("claim1", "robot-push"),
            row("claim1", "robot-push-simple", a="se-frozen"),  # only claim1 has it
            row("push-simple-td3", "robot-push-simple", n=6),
            row("push-td3-3000", "robot-push"),
            row("bf16-equivalence", "robot-push-simple", claim="precision"),
            # reuses push-simple-td3's runs but has fewer seeds: settles nothing of it
            row("claim4-baseline-form", "robot-push-simple", n=3),
        ]
    )
    table["superseded_by"] = superseded_by(table, list_studies(STUDIES_DIR))
    assert table.superseded_by.tolist() == ["push-simple-td3", "push-td3-3000", "", "", "", "", ""]
    main = "\n".join(claims_markdown(table))
    earlier = claims_markdown(table, superseded=True)
    assert main.count("[`claim1`]") == 1 and len(earlier) == 2 + 2
    assert "(see [`push-simple-td3`](push-simple-td3/README.md))" in earlier[2]


def test_a_panel_with_no_runs_yet_shows_its_planned_budget():
    """Until both arms have runs, a claims row names the study's planned episodes (here the
    shipped push-td3-3000's 3,000) rather than a dash; with runs, the episode they were read at."""
    from serlfd_cli.studies.paper import claims_markdown
    from serlfd_cli.studies.schema import Cell

    study = next(s for s in list_studies(STUDIES_DIR) if s.name == "push-td3-3000")
    planned = study.recipe(Cell("robot-push/td3", "se-rfree", 0)).train.episodes
    assert planned == 3000

    def row(episodes, budget):
        return dict(
            claim="1", domain="robot-push", agent="td3", arm_a="se-rfree", arm_b="rlfd",
            metric="final_score", study="push-td3-3000", n_a=0, n_b=0, episodes=episodes,
            budget=budget, diff=math.nan, ci_low=math.nan, ci_high=math.nan, p=math.nan,
            verdict="undecided", mean_a=math.nan, mean_b=math.nan, paper_a=29.0, paper_b=0.5,
        )  # fmt: skip

    lines = claims_markdown(pd.DataFrame([row(math.nan, planned), row(2990.0, planned)]))
    assert "Robot-Push TD3, 3000 ep. planned |" in lines[2]
    assert "Robot-Push TD3, 2990 ep. |" in lines[3]
    # a claims.csv written before the budget column still reads
    old = pd.DataFrame([row(math.nan, planned)]).drop(columns="budget")
    assert "Robot-Push TD3, – ep. |" in claims_markdown(old)[2]


def test_a_fresh_store_with_a_weaker_seed_keeps_the_committed_explanation_figure():
    """The explanation figure is the best run's: a store that lacks it keeps the committed
    figure, and only an arm with no figure falls back to the best run the store has."""
    from serlfd_cli.studies.report import run_to_explain

    best_first = ["seed92", "seed777", "seed450"]
    store = {"seed450": [999, 1000]}  # a later checkout ran seed 450 alone
    assert run_to_explain(best_first, lambda e: store.get(e, []), committed=True) is None
    assert run_to_explain(best_first, lambda e: store.get(e, []), committed=False) == (
        "seed450",
        [999, 1000],
    )
    store["seed92"] = [1000]
    assert run_to_explain(best_first, lambda e: store.get(e, []), committed=True) == (
        "seed92",
        [1000],
    )
    assert run_to_explain([], lambda e: [], committed=False) is None


def test_pacman_scores_get_two_decimals_and_robot_scores_one():
    """A Pacman episode scores 0 or 1, so its means (0.16 against 0.11) need two decimals where a
    robot score's tens need one: the claims table and the study screen lines follow the domain.
    An AUC or a share gets three whatever the domain."""
    from serlfd_cli.studies.paper import claims_markdown
    from serlfd_cli.studies.report import metric_digits, score_digits

    assert score_digits("pacman") == 2 and score_digits("robot-push") == 1
    assert score_digits("a-domain-nobody-registered") == 1

    assert metric_digits("robot-push", "final_score") == 1
    assert metric_digits("robot-push", "se_heldout_auc") == metric_digits("pacman", "x") == 3

    def row(domain, mean_a, mean_b, metric="final_score"):
        return dict(
            claim="5", domain=domain, agent="sql", arm_a="se-rfree", arm_b="rlfd",
            metric=metric, study="claim5-pacman", n_a=3, n_b=3, episodes=300.0,
            budget=300, diff=mean_a - mean_b, ci_low=-0.21, ci_high=0.104, p=0.5,
            verdict="undecided", mean_a=mean_a, mean_b=mean_b, paper_a=math.nan,
            paper_b=math.nan,
        )  # fmt: skip

    pacman, robot, auc = claims_markdown(
        pd.DataFrame(
            [
                row("pacman", 0.113, 0.16),
                row("robot-push", 52.53, 51.0),
                row("robot-push", 0.7, 0.727, "se_heldout_auc"),
            ]
        )
    )[2:]
    assert "| 0.11 / 0.16 |" in pacman and "-0.05 [-0.21, +0.10]" in pacman
    assert "| 52.5 / 51.0 |" in robot and "+1.5 [-0.2, +0.1]" in robot
    assert "| 0.700 / 0.727 |" in auc and "-0.027 [-0.210, +0.104]" in auc


def test_the_smoke_pipeline_runs_into_a_new_folder_and_reports(tmp_path):
    """`make reproduce-paper PROFILE=smoke RESULTS=<new folder>` (the README's minute) ends with
    exit 0, the smoke study's page, a claims table with no claim rows and Fig. 3 (all "not run"),
    and `serlfd study report smoke --results` the same folder exits 0 too."""
    import subprocess
    import sys

    from conftest import SERLFD

    root = Path(__file__).resolve().parents[1]
    results = tmp_path / "fresh"
    out = subprocess.run(
        [
            sys.executable,
            root / "scripts/reproduce_paper.py",
            "--profile",
            "smoke",
            "--results",
            results,
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert (results / "smoke" / "README.md").is_file() and (results / "fig3.png").is_file()
    assert (results / "claims.csv").read_text().startswith("claim,domain,agent")
    again = subprocess.run(
        [*SERLFD, "study", "report", "smoke", "--results", results], capture_output=True, text=True
    )
    assert again.returncode == 0, again.stderr


def test_a_study_page_says_which_of_its_rows_a_later_study_settles(tmp_path):
    """claim1's Robot-Push-Simple comparison is settled by push-simple-td3 (which reuses its
    runs, six seeds a side); its Robot-Push one by push-td3-3000 (which supersedes its plan)."""
    import shutil

    from serlfd_cli.studies.report import settled_elsewhere

    for name in ("push-simple-td3", "push-td3-3000"):  # their committed ledgers only
        shutil.copytree(
            STUDIES_DIR.parent / "results" / name / "ledger", tmp_path / name / "ledger"
        )
    claim1 = next(s for s in list_studies(STUDIES_DIR) if s.name == "claim1")

    def row(domain, a, n):
        return dict(domain=domain, agent="td3", arm_a=a, arm_b="rlfd", n_a=n, n_b=n)

    comps = pd.DataFrame(
        [
            row("robot-push-simple", "se-rfree", 3),
            row("robot-push-simple", "se-frozen", 3),  # no later study has it
            row("robot-push", "se-rfree", 0),
        ]
    )
    by = settled_elsewhere(claim1, comps, tmp_path)
    assert by[0].startswith("push-simple-td3 (") and by[1] == ""
    assert by[2].startswith("push-td3-3000 (")
