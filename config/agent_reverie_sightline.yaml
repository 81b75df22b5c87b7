# Stages 2 + 3 of both REVERIE agents on sightline observations (navq_core/observations/sightline.py:
# a viewpoint sees its own BBox objects plus those annotated at the viewpoints in its line of sight,
# within 6 m), one recipe for both (the shipped REVERIE-text recipe: 700 offline teacher-forced
# batches of 128 states on real + generated instructions, room head, floor cue, no DAgger):
#   navq augment --out runs/augment/reverie_aug.json
#   navq train qmodel --config config/qmodel_reverie_sightline.yaml
#   navq train agent --config config/agent_reverie_sightline.yaml                       # NavQ
#   navq train agent --config config/agent_reverie_sightline.yaml --set model.future=False q_source=none qmodel= out_dir=runs/sightline/base
# dev_scans: the Q-model's held-out scans, used for model selection only.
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
  room_classes: 29
  floor_emb: true
data:
  source: reverie
  data_dir: ../shared/data/reverie
  train_split: train
  dev_scans: [1pXnuDYAj8r, GdvgFV5R1Z5, S9hNv5qa7GM, SN83YJsR3w2, ULsKaCPVFJR, VVfe2KiqLaN, Vvot9Ly1tCj, p5wJjkQkbXX, s8pcmisQ38h, sT4fr6TAbpF]
  max_train_episodes: 0
  max_dev_episodes: 150
  observations: sightline:6   # 6 m, not the model's 8 m default: over three seeds NavQ at 6 m gains +2.3 SPL on its 8 m twins (docs/ablation_reverie_sightline, PREREG rule 12)
  extra_train_files: [runs/augment/reverie_aug.json]
encoder: minilm
q_source: model
qmodel: runs/sightline/qmodel/best.pt
gamma: 0.3
pretrain_mode: offline
offline_batch_size: 128
offline_cache_walks: 2048
pretrain_iters: 700
dagger_iters: 0
batch_size: 12
warmup_iters: 100
min_lr_ratio: 0.1
room_weight: 0.3
precision: fp32
lr: 5.0e-4
teacher_weight: 0.2
sample_weight: 1.0
og_weight: 1.0
progress_weight: 1.0
max_steps: 15
eval_every: 175
seed: 0
out_dir: runs/sightline/navq
device: cpu
threads: 1
