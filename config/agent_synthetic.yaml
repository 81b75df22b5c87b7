# Stages 2 + 3 of the NavQ agent at CPU size on synthetic houses (MiniLM text observations).
#   navq train agent --config config/agent_synthetic.yaml --set qmodel=checkpoints/synthetic/qmodel.pt
# The history-only baseline: --set model.future=False q_source=none out_dir=runs/agent_synthetic_baseline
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
data:
  source: synthetic
  train_seeds: [0, 200]
  dev_seeds: [100000, 100030]   # val_unseen houses (model selection); test_unseen stays untouched
  episodes_per_house: 5
  max_dev_episodes: 90
encoder: minilm
q_source: model
qmodel: checkpoints/synthetic/qmodel.pt
pretrain_iters: 250
dagger_iters: 150
batch_size: 8
lr: 5.0e-4
teacher_weight: 0.2
sample_weight: 1.0
og_weight: 1.0
progress_weight: 1.0
max_steps: 15
eval_every: 100
seed: 0
out_dir: runs/agent_synthetic
device: cpu
threads: 1
