#!/usr/bin/env bash
# Per-iteration time of the image path at both sizes on this CPU (1 thread, generated DUET-layout rows on two shared scans).
cd "$(dirname "$0")/.."
F=runs/duet_timing/files
.venv/bin/python -m tests.duet_files $F > /dev/null  # generated rows in DUET's layout, two shared scans
common="data.data_dir=../shared/data/reverie data.view_features=$F/views.hdf5 data.object_features=$F/objects.hdf5 data.dev_split= data.train_scans=['GdvgFV5R1Z5'] data.dev_scans=['gZ6f7yhEvPG'] data.max_dev_episodes=1 device=cpu threads=1 eval_every=100000"
for prec in fp32 bf16; do
  .venv/bin/navq train agent --config config/agent_reverie_duet.yaml --set $common precision=$prec pretrain_iters=4 dagger_iters=0 out_dir=runs/duet_timing/paper_s2_$prec > runs/duet_timing/paper_s2_$prec.log 2>&1
  .venv/bin/navq train agent --config config/agent_reverie_duet.yaml --set $common precision=$prec pretrain_iters=0 dagger_iters=3 batch_size=8 lr=1e-5 out_dir=runs/duet_timing/paper_s3_$prec > runs/duet_timing/paper_s3_$prec.log 2>&1
done
.venv/bin/navq train agent --config config/agent_reverie_duet_cpu.yaml --set $common pretrain_iters=20 dagger_iters=0 batch_size=16 out_dir=runs/duet_timing/cpu_s2 > runs/duet_timing/cpu_s2.log 2>&1
.venv/bin/navq train agent --config config/agent_reverie_duet_cpu.yaml --set $common pretrain_iters=0 dagger_iters=20 batch_size=8 out_dir=runs/duet_timing/cpu_s3 > runs/duet_timing/cpu_s3.log 2>&1
echo done
