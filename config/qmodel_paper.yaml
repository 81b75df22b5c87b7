# Stage 1 (Q-model) at the paper's sizes (NavQ, ICCV 2025): 4 layers, hidden 768, 12 heads,
# batch 128, lr 1e-5, 30k iterations (one GPU). The paper uses CLIP ViT-B features (512-d);
# for a CLIP encoder set encoder: clip:<model>:<weights> and in_dim / q_dim to 512.
model:
  in_dim: 384
  q_dim: 384
  d_model: 768
  n_layer: 4
  n_head: 12
  dropout: 0.1
  max_nodes: 64
  mask_ratio: 0.15
data:
  source: synthetic
  train_seeds: [0, 1000]        # every synthetic training house
  val_seeds: [100000, 100100]   # val_unseen houses
  max_len: 20
  bucket: 8          # batches grouped by walk length (less padding)
  val_samples: 2048
  workers: 8
encoder: minilm
gamma: 0.5
batch_size: 128
lr: 1.0e-5
min_lr_ratio: 0.1
warmup_iters: 1000
weight_decay: 0.01
grad_clip: 1.0
mae_iters: 3000
iters: 30000
eval_every: 1000
seed: 0
out_dir: out/qmodel_paper
device: cuda
