#!/usr/bin/env bash
# One transfer experiment of pretrained/RESEARCH.md: train a 600-step PR-Net on the embedded synthetic indoor
# scenes at 96x128 (batch 8, ~89 points = NYU's density at 304x228), then score it on the real NYU frames.
#   bash pretrained/experiments/run.sh NAME [--config.field=value ...]      (from the repository root)
# Writes runs_exp/NAME (work directory), runs_exp/NAME.log and runs_exp/NAME.score.json.
set -euo pipefail
name=$1; shift
wd=runs_exp/$name
mkdir -p runs_exp
start=$(date +%s)
python train.py --config configs/synthetic.py --workdir "$wd" \
  --config.data.height=96 --config.data.width=128 --config.data.num_sparse=89 --config.batch_size=8 \
  --config.data.train_size=800 --config.num_epochs=6 --config.optim.decay_every_epochs=2 --config.data.val_size=16 \
  --config.eval_every_epochs=2 --config.num_val_pictures=2 --config.log_every_steps=20 --config.checkpoint_every_steps=0 \
  --config.progress_bar=False "$@" > "$wd.log" 2>&1
echo "train_seconds $(( $(date +%s) - start ))" >> "$wd.log"
python pretrained/experiments/score_real.py "$wd" > "$wd.score.json"
