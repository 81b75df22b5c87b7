# The paper's Table 4 rows and gamma table on synthetic houses, at a CPU budget:
#   navq ablate --config config/ablate_synthetic.yaml
# Every row trains stages 2 + 3 from config/agent_synthetic.yaml with the shared overrides
# below (the same budget and seed for every row), selects its checkpoint by dev SPL on
# val_unseen houses, and is evaluated once on test_unseen houses.
# The budget below (60 teacher-forced + 40 DAgger iterations) is what fitted one 2-core CPU
# session: at it the agents are barely trained (see runs/.../table4.md), so the rows differ
# by noise. For the paper's comparison raise it, e.g. --set "agent_overrides=['pretrain_iters=250','dagger_iters=150',
# 'eval_every=100','data.max_dev_episodes=90']" out_dir=runs/ablate_long (~40 min per row here).
agent_config: config/agent_synthetic.yaml
# model.fe_layers=4: the depth docs/ablation_synthetic was measured at (agent_synthetic.yaml now says 2)
agent_overrides: [pretrain_iters=60, dagger_iters=40, eval_every=50, data.max_dev_episodes=40, model.fe_layers=4]
qmodel: checkpoints/synthetic/qmodel.pt   # gamma 0.5 (checkpoints/synthetic/MANIFEST.md)
base_gamma: 0.5
# The gamma table's Q-models: the recipe of checkpoints/synthetic/qmodel.pt with another gamma.
qmodel_config: config/qmodel_small.yaml
qmodel_overrides: [mae_iters=200, iters=1500, eval_every=250, data.workers=1, data.max_len=10, batch_size=16]
gammas: [0.0, 0.3, 0.5, 0.7]
eval_args: [--synthetic, test_unseen, --houses, "40", --episodes-per-house, "2"]
rows:
  - {name: baseline, label: "(1) no future branch (history-only DUET)", overrides: [model.future=False, q_source=none, qmodel=]}
  - {name: fe_only, label: "(2) FE without QM (FE sees the observed views)", overrides: [q_source=observed]}
  - {name: qm_only, label: "(3) QM without FE (Q-features into GE)", overrides: [model.future=False, model.q_into_ge=True]}
  - {name: no_progress, label: "(4) QM + FE, no progress losses", overrides: [progress_weight=0.0]}
  - {name: full, label: "(5) QM + FE (NavQ)", overrides: []}
  - {name: gt_ge, label: "(6) GT Q-features into GE", overrides: [model.future=False, model.q_into_ge=True, q_source=gt]}
  - {name: gt_fe, label: "(7) GT Q-features into FE (upper bound)", overrides: [q_source=gt]}
out_dir: runs/ablate_synthetic
jobs: 2
