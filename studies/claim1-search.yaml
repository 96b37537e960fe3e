# The explainer search of 2026-12-15 (results/claim1/README.md): eight SE-Net configurations on
# one search seed that no confirmation run uses; the rule picks by the explainer, never the score.
name: claim1-search
claim: null
question: >-
  Which SE-Net configuration explains Push-Simple's demonstrations best (held-out AUC and
  explanation accuracy), on a seed the confirmation never sees?
written: 2026-12-18, from the 2026-12-15 plan (which picked r0, now the r-free logit)
profile: quick
episodes: 300
seeds: [11]
panels: [robot-push-simple/td3]
arms:
  - {label: search-literal, variant: se, about: "the paper"}
  - {label: search-r0, variant: se-rfree, about: "r out of the logit"}
  - {label: search-lq0, variant: se, set: [td3.log_q_constant=0], about: "log q = 0 instead of log 0.1"}
  - {label: search-r0-lq0, variant: se-rfree, set: [td3.log_q_constant=0], about: "both"}
  - {label: search-r0-gauss, variant: se-rfree, set: [td3.log_q=gaussian], about: "q as the exploration noise's density"}
  - {label: search-r0-lq0-norm, variant: se-rfree, set: [td3.log_q_constant=0, senet.u_in_state=normalise], about: "r0-lq0 with u normalised in the state"}
  - {label: search-r0-onehot, variant: se-rfree, set: [senet.encoding=onehot], about: "the authors' one-hot predicate encoding"}
  - label: search-authors
    variant: se
    set: [senet.encoding=onehot, senet.log_p_clamp=50, senet.u_in_state=clip, td3.target_noise_schedule=exploration]
    about: the authors' TD3 code as read
screen:
  metrics: [se_heldout_auc, se_explanation_accuracy]   # their mean over the window, then averaged
  window: 50
  tie: 0.02              # within this of the best: the higher final score wins
