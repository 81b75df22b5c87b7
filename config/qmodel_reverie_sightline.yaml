# Stage 1 (Q-model) on the REVERIE train scans with sightline observations (what a camera sees:
# a viewpoint's own BBox objects plus those annotated at the viewpoints in its line of sight,
# within 6 m; navq_core/observations/sightline.py), MiniLM text.
#   navq train qmodel --config config/qmodel_reverie_sightline.yaml
# The recipe that made foresight pay on the synthetic houses: gamma 0.3 (the gamma table's best on
# both data sets) and the candidate-ranking term (rank_weight 0.1); iterations sized to a 2-core CPU.
# dev_scans: the 10 held-out dev-unseen scans of config/qmodel_reverie.yaml (never trained on).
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
  observations: sightline:6   # 6 m, not the model's 8 m default: over three seeds NavQ at 6 m gains +2.3 SPL on its 8 m twins (docs/ablation_reverie_sightline, PREREG rule 12)
  scans: []          # every connectivity scan not in dev_scans
  dev_scans: [1pXnuDYAj8r, GdvgFV5R1Z5, S9hNv5qa7GM, SN83YJsR3w2, ULsKaCPVFJR, VVfe2KiqLaN, Vvot9Ly1tCj, p5wJjkQkbXX, s8pcmisQ38h, sT4fr6TAbpF]
  max_len: 10
  bucket: 8
  val_samples: 256
  workers: 1
encoder: minilm
gamma: 0.3
rank_weight: 0.1
batch_size: 32
lr: 1.0e-3
min_lr_ratio: 0.1
warmup_iters: 100
weight_decay: 0.01
grad_clip: 1.0
mae_iters: 300
iters: 3000
eval_every: 500
seed: 0
out_dir: runs/sightline/qmodel
device: cpu
threads: 1
