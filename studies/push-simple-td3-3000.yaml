# Issue 39: does claim 1 on Robot-Push-Simple survive the paper's budget? Written 2026-12-25,
# before any of its runs. Known then: at 1,000 episodes (push-simple-td3, six seeds a side)
# TD3fD+SE (r-free) beat TD3fD, 34.1 against 5.1, +29.0 [+16.1, +42.0]; on Robot-Push TD3fD caught
# up with +SE between episodes 2,100 and 2,500 (push-td3-3000), so a gain at 1,000 episodes may not
# last to 3,000.
# The rule: holds when each arm has 3 seeds and Welch's two-sided 95% interval of the difference
# of mean final scores lies above 0; min_effect (10 points) is not part of holds, only what a
# "fails" must rule out. The Holm correction and the exact rank test are reported beside the
# verdict over this study's one comparison (so Holm changes nothing); the verdict is the rule's.
# The seeds are push-simple-td3's first three; its 1,000-episode runs are not reused (another
# budget, another digest). All runs in portable numerics, one thread each.
name: push-simple-td3-3000
claim: 1
question: >-
  On Robot-Push-Simple with TD3 at the paper's 3,000 episodes, does TD3fD+SE (r-free logit) still
  beat TD3fD?
written: "2026-12-25"
profile: paper
episodes: 3000
seeds: [777, 92, 450]
panels: [robot-push-simple/td3]
paper:
  robot-push-simple/td3: {rlfd: 1, se-rfree: 37}
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD"}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE with the r-free logit"}
comparisons:
  - {a: se-rfree, b: rlfd, claim: 1}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
