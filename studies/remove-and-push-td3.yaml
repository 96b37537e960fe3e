# Issue 39: the paper's third robot domain (Fig. 3, Robot-Remove-and-Push), TD3, at the paper's
# 6,000 episodes. Written 2026-12-25, before any run of this domain past a smoke test.
# Known then (results/env-fidelity/difficulty.csv, our env): the score is 50 for a success and 0
# otherwise; a uniformly random policy succeeds in 2% of 100 episodes (mean score 1.0) and the
# scripted expert in 96% of 50, in 7.7 steps on average. The paper's figure ends near ~3.5 for
# TD3fD (7% of episodes a success) and ~11 for +SE (22%).
# Plan:
#  1. A pilot: seed 777 of rlfd and se-rfree only (`study run remove-and-push-td3 --arms rlfd
#     --arms se-rfree --seeds 777`). Their curves and the SE-Net's diagnostics are looked at
#     before the other seeds run, and what they show is added here as a dated comment. The pilot
#     changes nothing of the recipe, the seeds or the rule below; it can only stop the study (for
#     example a domain that no arm ever solves), and that stop would be reported with its numbers.
#  2. Seeds 92 and 450 of rlfd and se-rfree; then se (the paper's logit) on all three; then, as
#     time allows, se-nu-rfree, se-nrs-rfree and gan-gcl.
#  3. If our Remove-and-Push is far easier or harder than the paper's (TD3fD near 3.5, +SE near 11
#     at 6,000), the page says so beside the difficulty numbers above.
# The rule: a comparison holds when each arm has 3 seeds and Welch's two-sided 95% interval of
# the difference of mean final scores lies above 0; min_effect is not part of holds: it is the
# gain (5 points, a tenth more successes) that a "fails" must rule out (hi < 5). The Holm
# correction and the exact rank test, reported beside the verdict, run over this study's
# comparisons (the family); the verdict is the rule's.
# All runs in portable numerics, one thread each (serlfd study verify can rerun any of them).
# 2026-12-25, after the pilot (seed 777 of rlfd and se-rfree, in the ledger), before seeds 92 and
# 450: both arms learn (final 30.5 and 38.0, 61% and 76% successes), so our Remove-and-Push is far
# easier than the paper's (~3.5 and ~11); the page says so (results/remove-and-push-td3/notes.md).
# The SE-Net ranks the goal predicates first but calls most held-out failures successes. Nothing
# in the plan, the recipe or the rule changes; the other seeds run as planned.
name: remove-and-push-td3
claim: 1
question: >-
  On Robot-Remove-and-Push (sparse reward, 20 predicates) with TD3 at the paper's 6,000 episodes,
  does TD3fD+SE (r-free logit, then the paper's) beat TD3fD (claim 1); as time allows, do the
  variants with u in the state beat +SE+nu (claim 2), and does +SE beat SA-GAN-GCL (claim 4)?
written: "2026-12-25"
profile: paper
episodes: 6000
seeds: [777, 92, 450]
panels: [robot-remove-and-push/td3]
paper:
  robot-remove-and-push/td3: {rlfd: 3.5, se: 11, se-rfree: 11, se-nu-rfree: 0, se-nrs-rfree: 13, gan-gcl: 0}
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD"}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE with the r-free logit"}
  - {label: se, variant: se, about: "TD3fD+SE with the paper's logit"}
  - {label: se-nu-rfree, variant: se-nu-rfree, about: "+SE+nu (no u in the state), r-free logit (as time allows)"}
  - {label: se-nrs-rfree, variant: se-nrs-rfree, about: "+SE+nrs (no shaping), r-free logit (as time allows)"}
  - {label: gan-gcl, variant: gan-gcl, about: "SA-GAN-GCL as the paper's Eq. 2 (as time allows)"}
comparisons:
  - {a: se-rfree, b: rlfd, claim: 1}
  - {a: se, b: rlfd, claim: 1}
  - {a: se-rfree, b: se-nu-rfree, claim: 2}
  - {a: se-nrs-rfree, b: se-nu-rfree, claim: 2}
  - {a: se-rfree, b: gan-gcl, claim: 4}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 5
