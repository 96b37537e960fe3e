# Issue 24, item 4: claim 3 for SAC with the explaining (r-free) SE-Net. Written 2026-12-18
# before any SAC run with the r-free logit. SACfD's runs are claim3-sac's (same recipe).
name: claim3-sac-rfree
claim: 3
question: >-
  Does SACfD+SE with the r-free logit beat SACfD on Robot-Push-Simple and Robot-Push at 1,000
  episodes?
written: "2026-12-18"
profile: quick
episodes: 1000
seeds: [777, 92, 450]
reuse: [claim3-sac]
panels: [robot-push-simple/sac, robot-push/sac]
paper:
  robot-push-simple/sac: {rlfd: 39.5, se-rfree: 35}
  robot-push/sac: {rlfd: 4.5, se-rfree: 29}
arms:
  - {label: rlfd, variant: rlfd, about: "SACfD"}
  - {label: se-rfree, variant: se-rfree, about: "SACfD+SE with the r-free logit"}
comparisons:
  - {a: se-rfree, b: rlfd, claim: 3}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
