# Why claim 4 fails on Robot-Push-Simple where the paper's Fig. 3 has SA-GAN-GCL at ~6: is it the
# form of the baseline? Written 2026-12-22, after push-simple-td3's six gan-gcl runs (mean 38.0)
# and before any 1,000-episode run of gan-gcl-potential.
# gan-gcl is the paper's Eq. 2 (a learned reward r^(s,a) minus log q of the exploration policy,
# absorbing states after terminal steps: serlfd_cli/explain/airl.py). gan-gcl-potential is this
# project's first form: f = h(s') - h(s) minus a constant log q, with no absorbing state, so every
# step pays about +2.3 while success and a fall end the episode (the survival bias of Kostrikov et
# al. 2019, "Discriminator-Actor-Critic"). If that form scores far below the faithful one, the
# paper's ~6 is what a baseline with this bias gets, and claim 4's failure here is about the
# baseline, not about SE. The gan-gcl runs are push-simple-td3's (same label, seed and digest).
name: claim4-baseline-form
claim: 4
question: >-
  On Robot-Push-Simple with TD3 at 1,000 episodes, does the faithful SA-GAN-GCL (Eq. 2) beat the
  survival-biased potential form, and does that form score near the paper's ~6?
written: "2026-12-22"
profile: quick
episodes: 1000
seeds: [777, 92, 450]
reuse: [push-simple-td3]
panels: [robot-push-simple/td3]
paper:
  robot-push-simple/td3: {gan-gcl: 6}
arms:
  - {label: gan-gcl, variant: gan-gcl, about: "SA-GAN-GCL as the paper's Eq. 2"}
  - {label: gan-gcl-potential, variant: gan-gcl-potential, about: "SA-GAN-GCL, potential f and constant log q (survival-biased)"}
comparisons:
  # holds: the faithful form is ahead (the interval above 0); fails: it is not 10 points ahead
  # (the interval below 10); a control of the baseline, not a test of SE
  - {a: gan-gcl, b: gan-gcl-potential, claim: baseline}
rule:
  statistic: final_score
  test: welch
  level: 0.05
  min_seeds: 3
  min_effect: 10
