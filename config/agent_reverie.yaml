# Stages 2 + 3 of the NavQ agent at CPU size on the REVERIE train scans (MiniLM text observations).
#   navq train agent --config config/agent_reverie.yaml
# The history-only baseline (same code, future branch off):
#   navq train agent --config config/agent_reverie.yaml --set model.future=False q_source=none qmodel= out_dir=runs/agent_reverie_baseline
# dev_scans: the Q-model's held-out scans (config/qmodel_reverie.yaml), used for model selection only.
model:
  text_dim: 384
  view_dim: 384
  q_dim: 384
  hidden: 128
  n_head: 4
  text_layers: 2
  pano_layers: 2
  ge_layers: 4
  le_layers: 4
  fe_layers: 2   # the shipped agents' FE depth: as good as 4 layers on REVERIE dev-unseen, 2.7 vs 4.7 ms (docs/ablation_reverie_text, "FE depth")
  dropout: 0.1
  max_steps: 32
  max_text_len: 64
  future: true
  q_into_ge: false
  progress_heads: true
  future_dropout: 0.1
  obj_match_logit: true   # REVERIE: many objects per viewpoint, grounding needs the name match early
data:
  source: reverie
  data_dir: ../shared/data/reverie
  train_split: train
  dev_scans: [1pXnuDYAj8r, GdvgFV5R1Z5, S9hNv5qa7GM, SN83YJsR3w2, ULsKaCPVFJR, VVfe2KiqLaN, Vvot9Ly1tCj, p5wJjkQkbXX, s8pcmisQ38h, sT4fr6TAbpF]
  max_train_episodes: 0
  max_dev_episodes: 150
encoder: minilm
q_source: model
qmodel: checkpoints/reverie_text/qmodel.pt
pretrain_iters: 100
dagger_iters: 100
batch_size: 8
lr: 5.0e-4
teacher_weight: 0.2
sample_weight: 1.0
og_weight: 1.0
progress_weight: 1.0
max_steps: 15
eval_every: 50
seed: 0
out_dir: runs/agent_reverie_navq
device: cpu
threads: 1
