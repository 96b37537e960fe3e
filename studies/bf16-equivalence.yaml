# Issue 27: is bf16 training (train.precision=bf16) equivalent to fp32 for what the studies
# measure? Written 2026-12-18 before any bf16 run longer than a smoke test. Precisions are never
# mixed inside one comparison of another study: a study may take bf16 for all its arms once the
# comparisons here hold.
name: bf16-equivalence
claim: null
question: >-
  Is TD3fD+SE (r-free logit) on Robot-Push-Simple at 1,000 episodes, and SQLfD+SE on Pacman at
  100 episodes, non-inferior in bf16 to fp32: the final score within the margin, and the SE-Net's
  held-out AUC and explanation accuracy within theirs?
written: "2026-12-18"
profile: quick
seeds: [777, 92, 450]
reuse: [claim1]         # the fp32 Push-Simple runs are claim 1's
panels: [robot-push-simple/td3, pacman/sql]
arms:
  - {label: se-rfree, variant: se-rfree, panels: [robot-push-simple/td3], about: "TD3fD+SE (r-free logit), fp32"}
  - label: se-rfree-bf16
    variant: se-rfree
    set: [train.precision=bf16]
    panels: [robot-push-simple/td3]
    about: "TD3fD+SE (r-free logit), bf16 where it pays"
  - {label: se-p100, variant: se, set: [train.episodes=100], panels: [pacman/sql], about: "SQLfD+SE (paper logit), fp32, 100 episodes"}
  - label: se-p100-bf16
    variant: se
    set: [train.episodes=100, train.precision=bf16]
    panels: [pacman/sql]
    about: "SQLfD+SE (paper logit), bf16, 100 episodes"
comparisons:
  # non-inferiority: bf16 - fp32 must stay above -margin; margins fixed now: 10 points on the
  # robot (the smallest gain the claims count), 0.1 on Pacman (scores 0 to 1), and the SE-Net's
  # diagnostics within 0.05 (AUC) and 0.1 (explanation accuracy)
  - a: se-rfree-bf16
    b: se-rfree
    claim: precision
    margin: 10
    metrics: {se_heldout_auc: 0.05, se_explanation_accuracy: 0.1}
  - a: se-p100-bf16
    b: se-p100
    claim: precision
    margin: 0.1
    metrics: {se_heldout_auc: 0.05}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
