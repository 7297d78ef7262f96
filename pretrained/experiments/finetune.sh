#!/usr/bin/env bash
# One real-frame experiment of pretrained/RESEARCH.md (issue 21): train with a config (default
# configs/finetune_hololens.py: fine-tune pretrained/indoor on the HoloLens train split), then score the
# final weights on the HoloLens validation frames and the NYU frames (score_indoor.py).
#   [NOSCORE=1] bash pretrained/experiments/finetune.sh NAME [--config FILE] [--config.field=value ...]   (repository root)
# Writes runs_exp/NAME (work directory), runs_exp/NAME.log and runs_exp/NAME.score.json.
set -euo pipefail
name=$1; shift
config=configs/finetune_hololens.py
if [ "${1:-}" = "--config" ]; then config=$2; shift 2; fi
wd=runs_exp/$name
mkdir -p runs_exp
start=$(date +%s)
python train.py --config "$config" --workdir "$wd" --config.progress_bar=False "$@" > "$wd.log" 2>&1
echo "train_seconds $(( $(date +%s) - start ))" >> "$wd.log"
[ "${NOSCORE:-0}" = 1 ] || python pretrained/experiments/score_indoor.py "$wd" --config.model.inference_max_side=256 > "$wd.score.json"
