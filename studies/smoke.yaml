# A check of the pipeline, not a claim: `make reproduce-paper PROFILE=smoke` (2-episode runs).
name: smoke
claim: null
question: Does the study pipeline run end to end (train, ledger, report) on this machine?
written: "2026-12-18"
profile: smoke
seeds: [777, 92]
panels: [robot-push-simple/td3]
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD"}
  - {label: se, variant: se, about: "TD3fD+SE with the paper's logit"}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE with the r-free logit"}
comparisons:
  - {a: se-rfree, b: rlfd}
  - {a: se, b: rlfd}
rule: {min_seeds: 2}
