# The paper's image setting at the paper's size and budget (README, "Reproduce the paper with image
# features"): DUET's view and object features (HDF5) for the agent, MiniLM text for the instruction,
# the Q-model's node descriptions and R(N); hidden 768 and DUET's REVERIE layer counts (9 text
# layers, 2 panorama layers, 4 cross-modal layers), a 4-layer FE. Meant for a GPU.
#   Stage 2 (DUET's pre-training budget: 100k steps of batch 16, lr 5e-5):
#     navq train agent --config config/agent_reverie_duet.yaml --set data.data_dir=DIR data.view_features=V.hdf5 data.object_features=O.hdf5
#   Stage 3 (DAgger, up to 200k iterations of batch 8, lr 1e-5, best by dev-unseen SPL), from stage 2's best:
#     navq train agent --config config/agent_reverie_duet.yaml --set ... pretrain_iters=0 dagger_iters=200000 batch_size=8 lr=1e-5 \
#       init_from=runs/duet/stage2/best.pt out_dir=runs/duet/stage3
# qmodel: a text Q-model of the same text observations (bbox) and encoder (minilm), e.g. the shipped
# REVERIE one or `navq train qmodel --config config/qmodel_reverie.yaml` at the paper's size.
# config/agent_reverie_duet_cpu.yaml is this file's CPU-size twin (the tests run it).
model:
  text_dim: 384        # MiniLM token embeddings (the instruction)
  view_dim: 768        # = data.view_feat_dim: DUET's feature columns
  q_dim: 384           # the Q-model's text space (MiniLM sentence embeddings)
  hidden: 768          # DUET's BERT width
  n_head: 12
  text_layers: 9       # DUET REVERIE: num_l_layers
  pano_layers: 2       # num_pano_layers
  ge_layers: 4         # num_x_layers (global and local cross-modal encoders)
  le_layers: 4
  fe_layers: 4         # the paper's FE depth
  dropout: 0.1
  feat_dropout: 0.4    # DUET's feat_dropout on the image rows
  max_steps: 32
  max_text_len: 200    # DUET's REVERIE max_instr_len
  future: true
  q_into_ge: false
  progress_heads: true
  future_dropout: 0.1
  obj_match_logit: false   # image objects have no text row to match (their cue is 0)
data:
  source: reverie
  data_dir: ../shared/data/reverie   # a full REVERIE folder (train, val_unseen) in practice
  train_split: train
  dev_split: val_unseen              # DUET selects on val_unseen; empty: data.dev_scans of train_split
  dev_scans: []
  max_train_episodes: 0
  max_dev_episodes: 0                # all of them
  observations: bbox                 # the text model of the view texts (the Q-model's)
  view_features: features/duet/views.hdf5      # DUET-layout view features: "<scan>_<vp>" -> (36, 768[+1000])
  object_features: features/duet/objects.hdf5  # DUET-layout object features with directions, sizes, obj_ids
  view_feat_dim: 768
  view_model: vit-b16-imagenet   # DUET's R2R/features/pth_vit_base_patch16_224_imagenet.hdf5; clip-<open_clip model> for open_clip image-embedding rows
encoder: minilm
q_source: model
qmodel: checkpoints/reverie_text/qmodel.pt   # bbox text, MiniLM, 384-d Q-features
gamma: 0.5
pretrain_mode: rollout
pretrain_iters: 100000
dagger_iters: 0
batch_size: 16
lr: 5.0e-5
warmup_iters: 1000
min_lr_ratio: 1.0
teacher_weight: 0.2
sample_weight: 1.0
og_weight: 1.0
progress_weight: 1.0
max_steps: 15
eval_every: 2000
seed: 0
out_dir: runs/duet/stage2
device: cuda
precision: bf16
threads: 0
