# Claim 3 for SAC (issue 16), the plan of results/claim3-sac/README.md as data: SACfD against
# SACfD+SE once SAC's q(a|s) is sound at the action bounds, with the paper's logit. Its 33 runs
# were finished on 2026-12-16 and come into the ledger from results/claim3-sac/histories.csv.gz.
name: claim3-sac
claim: 3
question: >-
  Does SACfD+SE (paper logit, q of the stored action clipped 1e-3 inside the bounds) beat SACfD
  on Robot-Push-Simple and Robot-Push at 1,000 episodes?
written: 2026-12-18, from the 2026-12-16 plan; the step cost -0.20108 is the one it measured
profile: quick
episodes: 1000
seeds: [777, 92, 450]
panels: [robot-push-simple/sac, robot-push/sac]
paper:
  robot-push-simple/sac: {rlfd: 39.5, se: 35}
  robot-push/sac: {rlfd: 4.5, se: 29}
arms:
  - label: rlfd
    variant: rlfd
    about: SACfD (on Push also seeds 11, 12 and 13, which nothing had seen)
    seeds: {robot-push/sac: [777, 92, 450, 11, 12, 13]}
  - label: se
    variant: se
    about: "SACfD+SE, paper logit, stored actions clipped 1e-3 inside the bounds (Push: also 11-13)"
    seeds: {robot-push/sac: [777, 92, 450, 11, 12, 13]}
  - {label: se-q1e-6, variant: se, set: [sac.log_q_epsilon=1e-6], about: "as the first build took q (clipped 1e-6 inside)"}
  - {label: se-logq-floor, variant: se, set: [sac.log_q_min=-10], about: "the discriminator's log q floored at -10"}
  - label: rlfd-cost-201
    variant: rlfd
    set: [train.step_cost=-0.20108]
    panels: [robot-push/sac]
    about: SACfD with a constant step cost equal to the +SE Push runs' mean shaping
comparisons:
  - {a: se, b: rlfd, claim: 3, seeds: [777, 92, 450]}
  - {a: se, b: rlfd, claim: null, panels: [robot-push/sac], seeds: [11, 12, 13]}
  - {a: se, b: rlfd, claim: null, panels: [robot-push/sac]}
  - {a: se-q1e-6, b: rlfd, claim: null}
  - {a: se, b: se-q1e-6, claim: null}
  - {a: se-logq-floor, b: rlfd, claim: null}
  - {a: se-logq-floor, b: se, claim: null}
  - {a: rlfd-cost-201, b: rlfd, claim: null}
  - {a: se, b: rlfd-cost-201, claim: null}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
