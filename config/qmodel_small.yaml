# Stage 1 (Q-model) at CPU size: navq train qmodel --config config/qmodel_small.yaml
# Synthetic training houses, MiniLM text features (R(N) = mean of a node's 36 view texts).
model:
  in_dim: 384        # MiniLM-L6 sentence embeddings
  q_dim: 384
  d_model: 128
  n_layer: 4
  n_head: 4
  dropout: 0.0        # CPU: dropout costs ~15% of a step; 200 houses of fresh random walks overfit little
  max_nodes: 64
  mask_ratio: 0.15
data:
  source: synthetic
  train_seeds: [0, 200]
  val_seeds: [100000, 100020]   # val_unseen houses
  max_len: 20
  bucket: 8          # batches grouped by walk length (less padding)
  val_samples: 512
  workers: 1         # GT-Q precompute processes (spawned: scripts need a __main__ guard)
encoder: minilm
gamma: 0.5
batch_size: 32
lr: 1.0e-3
min_lr_ratio: 0.1
warmup_iters: 100
weight_decay: 0.01
grad_clip: 1.0
mae_iters: 500
iters: 3000
eval_every: 250
seed: 0
out_dir: out/qmodel_small
device: cpu
