# CPU-size twin of config/agent_reverie_duet.yaml: the same image path at a size these 2-core
# machines run (the tests use it on generated files: tests/duet_files.py). Stages 2 and 3 in one run.
#   python -m tests.duet_files features/duet        # generated rows in DUET's layout (two shared scans)
#   navq train agent --config config/agent_reverie_duet_cpu.yaml
model:
  text_dim: 384
  view_dim: 768
  q_dim: 384
  hidden: 64
  n_head: 4
  text_layers: 1
  pano_layers: 1
  ge_layers: 1
  le_layers: 1
  fe_layers: 1
  dropout: 0.1
  feat_dropout: 0.4
  max_steps: 32
  max_text_len: 64
  future: true
  q_into_ge: false
  progress_heads: true
  future_dropout: 0.1
  obj_match_logit: false
data:
  source: reverie
  data_dir: ../shared/data/reverie
  train_split: train
  train_scans: [GdvgFV5R1Z5]        # the two scans tests/duet_files.py writes
  dev_scans: [gZ6f7yhEvPG]
  max_train_episodes: 16
  max_dev_episodes: 3
  observations: bbox
  view_features: features/duet/views.hdf5
  object_features: features/duet/objects.hdf5
  view_feat_dim: 768
  view_model: vit-b16-imagenet
encoder: minilm
q_source: model
qmodel: checkpoints/reverie_text/qmodel.pt
gamma: 0.5
pretrain_mode: rollout
pretrain_iters: 4
dagger_iters: 2
batch_size: 4
lr: 5.0e-4
max_steps: 15
eval_every: 3
seed: 0
out_dir: runs/duet_cpu
device: cpu
precision: fp32
threads: 1
