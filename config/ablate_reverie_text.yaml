# The paper's Table 4 rows and gamma table on the real REVERIE scans with text observations:
#   navq augment --out runs/augment/reverie_aug.json      # the generated instructions stage 2 reads
#   navq ablate --config config/ablate_reverie_text.yaml --only baseline fe_only full gt_fe
# Every row trains stages 2 + 3 from config/agent_reverie.yaml with the shipped agents' recipe
# (checkpoints/reverie_text/MANIFEST.md: 700 offline batches of 128 states on real + generated
# instructions, 60 DAgger iterations, fp32, one thread; ~60-75 min per row on a 2-core CPU,
# two rows side by side), selects its checkpoint by dev SPL on the first 150 episodes of the
# dev-unseen scans (data.dev_scans), and is evaluated once on all 1,604 episodes of those
# scans. The tables give each row's standard error and its paired difference to `baseline`.
# The gamma rows retrain the Q-model per gamma (~25-35 min each, checkpoints/reverie_text
# recipe) and then an agent on it: `--only gamma_0 gamma_0p3 gamma_0p7`.
agent_config: config/agent_reverie.yaml
agent_overrides:
  - pretrain_mode=offline
  - offline_batch_size=128
  - pretrain_iters=700
  - dagger_iters=60
  - batch_size=12
  - eval_every=175
  - precision=fp32
  - threads=1
  - warmup_iters=100
  - min_lr_ratio=0.1
  - offline_cache_walks=2048
  - room_weight=0.3
  - model.room_classes=29
  - model.floor_emb=True
  - "data.extra_train_files=['runs/augment/reverie_aug.json']"
  - model.fe_layers=4   # the depth the tables in docs/ablation_reverie_text were measured at (agent_reverie.yaml now says 2)
qmodel: checkpoints/reverie_text/qmodel.pt   # gamma 0.5 (checkpoints/reverie_text/MANIFEST.md)
base_gamma: 0.5
qmodel_config: config/qmodel_reverie.yaml
qmodel_overrides: [iters=4000, mae_iters=300, batch_size=32]
gammas: [0.0, 0.3, 0.5, 0.7]
eval_args: [--data-dir, ../shared/data/reverie, --split, train, --scans, 1pXnuDYAj8r, GdvgFV5R1Z5, S9hNv5qa7GM, SN83YJsR3w2, ULsKaCPVFJR, VVfe2KiqLaN, Vvot9Ly1tCj, p5wJjkQkbXX, s8pcmisQ38h, sT4fr6TAbpF]
rows:
  - {name: baseline, label: "(1) no future branch (history-only DUET)", overrides: [model.future=False, q_source=none, qmodel=]}
  - {name: fe_only, label: "(2) FE without QM (FE sees the observed views)", overrides: [q_source=observed]}
  - {name: qm_only, label: "(3) QM without FE (Q-features into GE)", overrides: [model.future=False, model.q_into_ge=True]}
  - {name: no_progress, label: "(4) QM + FE, no progress losses", overrides: [progress_weight=0.0]}
  - {name: full, label: "(5) QM + FE (NavQ)", overrides: []}
  - {name: gt_ge, label: "(6) GT Q-features into GE", overrides: [model.future=False, model.q_into_ge=True, q_source=gt]}
  - {name: gt_fe, label: "(7) GT Q-features into FE (upper bound)", overrides: [q_source=gt]}
  # not in the paper: a one-layer FE (navq bench latency --fe-layers 1: what it costs per decision)
  - {name: fe_1layer, label: "(5') QM + FE with 1 layer", overrides: [model.fe_layers=1]}
  # #13 item 2, each addition on its own: NavQ without the room head, and without the floor cue
  # (measured on navq.pt's 2-layer, gamma 0.3 recipe instead: docs/ablation_reverie_text, "Each #13 addition on its own")
  - {name: no_room, label: "(5b) QM + FE, no room head", overrides: [room_weight=0.0, model.room_classes=0]}
  - {name: no_floor, label: "(5c) QM + FE, no floor cue", overrides: [model.floor_emb=False]}
out_dir: runs/ablate_reverie_text
jobs: 2
