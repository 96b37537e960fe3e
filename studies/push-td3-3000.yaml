# Issue 24, item 3: Robot-Push (the ambiguous domain) at the paper's 3,000 episodes, TD3.
# Written 2026-12-18 before any of its runs. At 1,000 episodes (claim1) neither SE-Net beat
# TD3fD; the paper's figure runs 3,000 here.
name: push-td3-3000
claim: 1
question: >-
  On Robot-Push at the paper's 3,000 episodes, does TD3fD+SE with the r-free logit (and, if time
  allows, the paper's) beat TD3fD?
written: "2026-12-18"
profile: paper          # 3,000 episodes at the paper's settings
episodes: 3000
seeds: [777, 92, 450]
panels: [robot-push/td3]
paper:
  robot-push/td3: {rlfd: 0.5, se: 29, se-rfree: 29}
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD"}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE with the r-free logit"}
  - {label: se, variant: se, about: "TD3fD+SE with the paper's logit (if time allows)"}
comparisons:
  - {a: se-rfree, b: rlfd, claim: 1}
  - {a: se, b: rlfd, claim: 1}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
