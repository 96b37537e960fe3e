# Issue 24, item 3: Robot-Push (the ambiguous domain) at the paper's 3,000 episodes, TD3.
# Written 2026-12-18 before any of its runs. At 1,000 episodes (claim1) neither SE-Net beat
# TD3fD; the paper's figure runs 3,000 here.
# 2026-12-22, before any of its runs: an SA-GAN-GCL arm (claim 4, the paper's Eq. 2 as in
# push-simple-td3) is added, run if time allows after the rlfd and se-rfree arms (the queues name
# those with --arms first: study run alone goes seed by seed, every arm). On Robot-Push-Simple it
# matched TD3fD+SE (claim 4 failed there), where the 8 demonstrations are unambiguous; this arm
# asks the same on the ambiguous domain. Nothing else in the plan or the rule changed.
# Its Robot-Push rows replace claim1's (planned at 1,000 episodes, never run): supersedes.
# 2026-12-25, issue 39, before any of these runs: rlfd and se-rfree gain seeds 164, 41 and 786
# (six a side: at 3 v 3 the difference is +1.6 [-10.7, +13.9], undecided), and gan-gcl runs on all
# six. The new seeds run in portable numerics (the first three ran native, on an AMD EPYC); the
# recipe, the comparisons and the rule are unchanged. Order: rlfd and se-rfree seed by seed,
# then gan-gcl.
# 2026-12-25, a correction of the line above: claim1's Robot-Push arms did run at 1,000 episodes,
# on 2026-12-15 (r-free -4.8 [-14.0, 2.4], paper logit +4.5 [-5.2, 19.2], percentile bootstrap,
# n 3 v 3), but their MLflow store was lost: those runs survive only in
# results/claim1/notes.md, not in claim1's ledger.
name: push-td3-3000
claim: 1
question: >-
  On Robot-Push at the paper's 3,000 episodes, does TD3fD+SE with the r-free logit (and, if time
  allows, the paper's) beat TD3fD? And, if time allows, does it beat SA-GAN-GCL there (claim 4)?
written: "2026-12-18"
profile: paper          # 3,000 episodes at the paper's settings
episodes: 3000
seeds: [777, 92, 450]
panels: [robot-push/td3]
supersedes: [claim1]
paper:
  robot-push/td3: {rlfd: 0.5, se: 29, se-rfree: 29, gan-gcl: 3}
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD", seeds: [777, 92, 450, 164, 41, 786]}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE with the r-free logit", seeds: [777, 92, 450, 164, 41, 786]}
  - {label: se, variant: se, about: "TD3fD+SE with the paper's logit (if time allows)"}
  - {label: gan-gcl, variant: gan-gcl, about: "SA-GAN-GCL as the paper's Eq. 2 (if time allows)", seeds: [777, 92, 450, 164, 41, 786]}
comparisons:
  - {a: se-rfree, b: rlfd, claim: 1}
  - {a: se, b: rlfd, claim: 1}
  - {a: se-rfree, b: gan-gcl, claim: 4}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
