# Issue 29, item 3: does TD3fD move toward the paper's on the authors' settings? Written
# 2026-12-22, before any run on train.env_options. Only the factors whose demonstrations still
# succeed when replayed are run (results/env-fidelity/README.md, section 3): the authors' reward
# alone, and their reward with their table's edge 8 cm past the regions. control, start and
# objects need demonstrations recorded in that env and are not run here. TD3fD in our own env is
# claim 1's robot-push/td3 rlfd arm (same recipe, seeds and budget).
name: env-fidelity-td3
claim: null
question: >-
  On Robot-Push with TD3fD at 1,000 episodes, does training on the authors' reward (and on their
  reward with their table edge) lower the baseline's final score from ours toward the paper's
  ~0.5 (Fig. 3)?
written: "2026-12-22"
profile: quick
episodes: 1000
seeds: [777, 92, 450]
reuse: [claim1]
panels: [robot-push/td3]
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD in our env (claim 1's runs)"}
  - label: rlfd-authors-reward
    variant: rlfd
    set: ["train.env_options=[reward]"]
    about: "TD3fD on the authors' reward (50 on success alone, 25 per new entry, 100 x new progress)"
  - label: rlfd-authors-reward-edge
    variant: rlfd
    set: ["train.env_options=[reward, table_edge]"]
    about: "TD3fD on the authors' reward and their table edge (objects fall off 3 cm past a region)"
comparisons:
  # a - b > 0: our env's baseline succeeds more often than on the authors' setting. The two
  # rewards pay on different scales (a demonstration earns 127 under ours, 98 under theirs), so
  # the rule compares success rates; the page gives the scores beside them, and the paper's ~0.5
  # is a score under the authors' reward.
  - {a: rlfd, b: rlfd-authors-reward, claim: null}
  - {a: rlfd, b: rlfd-authors-reward-edge, claim: null}
  - {a: rlfd-authors-reward, b: rlfd-authors-reward-edge, claim: null}
rule:
  statistic: final_success   # each seed's success rate over its last 100 training episodes
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 0.1            # ten percentage points
