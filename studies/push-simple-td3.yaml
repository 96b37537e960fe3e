# Issue 24, item 2: claims 1, 2 and 4 on Robot-Push-Simple with TD3 at the paper's six seeds.
# Written 2026-12-18 before any run of seeds 164, 41 and 786, and before the faithful SA-GAN-GCL
# ran at all. Seeds 777, 92 and 450 of rlfd, se and se-rfree were seen by claim 1 (its
# 2026-12-15 numbers); the three new seeds are reported alone as well, as the unseen check.
# 2026-12-22, before any gan-gcl run: gan-gcl is serlfd_cli/explain/airl.py (Eq. 2 with a learned
# r^(s,a); q of each agent step is the density of the policy that sampled it, kept with the step;
# a demonstration's q and the absorbing state's are the mean log q of the agent's steps in the
# batch; absorbing states after terminal steps). Its discriminator shares the SE-Net's optimiser
# settings. Nothing in this file's plan or rule changed.
name: push-simple-td3
claim: 1
question: >-
  On Robot-Push-Simple with TD3 at 1,000 episodes and six seeds: does +SE beat TD3fD (claim 1),
  do the variants with u in the state (+SE, +SE+nrs) beat the one without (+SE+nu) (claim 2), and
  does +SE beat SA-GAN-GCL (claim 4)?
written: "2026-12-18"
profile: quick
episodes: 1000
seeds: [777, 92, 450, 164, 41, 786]
unseen_seeds: [164, 41, 786]
reuse: [claim1]          # runs of claim1's ledger with the same label, seed and digest count
panels: [robot-push-simple/td3]
paper:
  robot-push-simple/td3: {rlfd: 1, se: 37, se-rfree: 37, se-nu-rfree: 23, se-nrs-rfree: 41, gan-gcl: 6}
arms:
  - {label: rlfd, variant: rlfd, about: "TD3fD"}
  - {label: se-rfree, variant: se-rfree, about: "TD3fD+SE with the r-free logit"}
  - {label: se, variant: se, about: "TD3fD+SE with the paper's logit"}
  - {label: se-nu-rfree, variant: se-nu-rfree, about: "+SE+nu (no u in the state), r-free logit"}
  - {label: se-nrs-rfree, variant: se-nrs-rfree, about: "+SE+nrs (no shaping), r-free logit"}
  - {label: gan-gcl, variant: gan-gcl, about: "SA-GAN-GCL as the paper's Eq. 2: a learned reward minus log q of the exploration policy"}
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
  min_seeds: 6
  min_effect: 10
