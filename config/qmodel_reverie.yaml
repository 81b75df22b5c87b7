# Stage 1 (Q-model) at CPU size on the REVERIE train scans, MiniLM text observations
# (each view = the names of the objects its bounding boxes cover, see navq_core/data/reverie.py).
#   navq train qmodel --config config/qmodel_reverie.yaml
# dev_scans: 10 of the 60 REVERIE train scans held out as dev-unseen (never trained on, by the
# Q-model or the agents): random.Random(0).sample(sorted(train scans), 10).
model:
  in_dim: 384
  q_dim: 384
  d_model: 128
  n_layer: 4
  n_head: 4
  dropout: 0.0
  max_nodes: 64
  mask_ratio: 0.15
data:
  source: reverie
  reverie_dir: ../shared/data/reverie
  scans: []          # every connectivity scan not in dev_scans
  dev_scans: [1pXnuDYAj8r, GdvgFV5R1Z5, S9hNv5qa7GM, SN83YJsR3w2, ULsKaCPVFJR, VVfe2KiqLaN, Vvot9Ly1tCj, p5wJjkQkbXX, s8pcmisQ38h, sT4fr6TAbpF]
  max_len: 10
  bucket: 8
  val_samples: 256
  workers: 1
encoder: minilm
gamma: 0.5
batch_size: 16
lr: 1.0e-3
min_lr_ratio: 0.1
warmup_iters: 100
weight_decay: 0.01
grad_clip: 1.0
mae_iters: 200
iters: 1500
eval_every: 250
seed: 0
out_dir: runs/qmodel_reverie
device: cpu
