# Claim 1 (the paper's Sec. "Experiments", Fig. 3): does TD3fD+SE beat TD3fD?
# The plan of 2026-12-15 (results/claim1/README.md, committed before its runs), as data. Its
# search (claim1-search.yaml) picked the r-free logit on seed 11; these seeds never saw it.
name: claim1
claim: 1
question: >-
  Does TD3fD+SE beat TD3fD on Robot-Push-Simple and Robot-Push at 1,000 episodes, with the
  paper's SE-Net logit and with the r-free one, and do the controls (a frozen SE-Net, a constant
  step cost) rule out the cheap explanations of a gain?
written: 2026-12-18, from the 2026-12-15 plan; the step cost -0.03425 is the one that plan measured
profile: quick          # the paper's settings (2 updates per env step), 1,000 episodes
episodes: 1000
seeds: [777, 92, 450]
panels: [robot-push-simple/td3, robot-push/td3]
paper:                  # final scores read off the paper's Fig. 3
  robot-push-simple/td3: {rlfd: 1, se: 37, se-rfree: 37}
  robot-push/td3: {rlfd: 0.5, se: 29, se-rfree: 29}
arms:
  - label: rlfd
    variant: rlfd
    about: TD3fD, the baseline
  - label: se
    variant: se
    about: TD3fD+SE with the paper's logit (r inside the discriminator, Eq. 3 and 5)
  - label: se-rfree
    variant: se-rfree
    about: TD3fD+SE with the r-free logit (r out of the discriminator), the search's pick
  - label: se-frozen
    variant: se
    set: [senet.updates_per_episode=0]
    panels: [robot-push-simple/td3]
    about: TD3fD+SE (paper logit) with the SE-Net frozen at its initial weights
  - label: rlfd-cost-034
    variant: rlfd
    set: [train.step_cost=-0.03425]
    panels: [robot-push-simple/td3]
    about: TD3fD with a constant step cost equal to the paper-logit runs' mean shaping
  - label: se-nu-rfree
    variant: se-nu-rfree
    panels: [robot-push-simple/td3]
    about: the shaping without u in the agent's state (the paper's +SE+nu), r-free logit
  - label: se-nrs-rfree
    variant: se-nrs-rfree
    panels: [robot-push-simple/td3]
    about: u in the agent's state without the shaping (the paper's +SE+nrs), r-free logit
comparisons:
  - {a: se-rfree, b: rlfd}
  - {a: se, b: rlfd}
  - {a: se-rfree, b: se-frozen, claim: null}
  - {a: se-rfree, b: rlfd-cost-034, claim: null}
  - {a: se, b: se-frozen, claim: null}
  - {a: se, b: rlfd-cost-034, claim: null}
  - {a: se-frozen, b: rlfd, claim: null}
  - {a: rlfd-cost-034, b: rlfd, claim: null}
  - {a: se-rfree, b: se-nu-rfree, claim: null}
  - {a: se-rfree, b: se-nrs-rfree, claim: null}
rule:
  statistic: final_score   # each seed's mean score over its last 100 training episodes
  test: welch              # two-sided Welch t interval of mean(a) - mean(b)
  level: 0.05
  min_seeds: 3
  min_effect: 10           # a gain smaller than this (points) does not count as one
  # holds: n >= min_seeds and the 95% interval lies above 0; fails: n >= min_seeds and the
  # interval lies below min_effect (the data rule out a gain that matters); else undecided.
