# Issue 24, item 5: claim 5, a discrete domain. Written 2026-12-18 before any Pacman run past a
# smoke test. Measured first (this machine, one thread): a uniformly random policy's episodes
# last 66.7 steps on average (median 50, 90th percentile 144, 100 episodes, 1 success); SQLfD+SE
# takes about 90 ms an env step in fp32 on an idle core and about half that in bf16
# (scripts/benchmarks/precision.py). 300 episodes of ~70 to 150 steps are then 0.5 to 1.1 hours
# a run in fp32 and about half in bf16. The runs use bf16 only if bf16-equivalence holds on
# Pacman; otherwise this file is changed to fp32 before its first run, and says so.
# 2026-12-22, before any run: bf16-equivalence has not run and cannot run on the CPUs this
# project has had since (AMD EPYC, AVX2: no bfloat16 units, so train.precision=bf16 is refused),
# so, as planned above, the arms are fp32. Nothing else in the plan or the rule changed.
# 2026-12-22, still before any run: measured on this AMD EPYC, fp32 SQLfD+SE took 161.5 ms an env
# step on an idle core (about 260 ms beside two other trainings), so a run of 300 episodes of up
# to 150 steps would take up to 2 to 3.3 hours. The CNNs now run channels-last: 102.3 ms idle,
# 168 ms beside two trainings (scripts/bench_pacman_layout.py), so 0.6 to 2.1 hours a run. The
# budget stays 300 episodes.
# 2026-12-25, issue 39, before any of these runs: rlfd and se-rfree gain seeds 164, 41 and 786
# (six a side; at 3 v 3 the r-free difference is +0.11 [-0.43, +0.66], undecided). They run in
# portable numerics (the first three ran native, on an AMD EPYC). Recipe, comparisons and rule
# unchanged.
name: claim5-pacman
claim: 5
question: >-
  Does SQLfD+SE beat SQLfD on Pacman (the paper's discrete domain), with the r-free logit and
  with the paper's, at 300 episodes?
written: "2026-12-18"
profile: quick
episodes: 300
seeds: [777, 92, 450]
panels: [pacman/sql]
arms:
  - {label: rlfd, variant: rlfd, about: "SQLfD", seeds: [777, 92, 450, 164, 41, 786]}
  - {label: se-rfree, variant: se-rfree, about: "SQLfD+SE (r-free logit)", seeds: [777, 92, 450, 164, 41, 786]}
  - {label: se, variant: se, about: "SQLfD+SE (paper logit)"}
comparisons:
  - {a: se-rfree, b: rlfd}
  - {a: se, b: rlfd}
rule:
  statistic: final_score    # Pacman's score: 1 for a success (every ghost eaten while scared), else 0
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 0.1           # a tenth more successes over the last 100 episodes
