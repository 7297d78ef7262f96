#!/usr/bin/env bash
# The shipped indoor model from nothing, in two resumable stages (pretrained/indoor/MODEL.md), about 50 min on
# 2 CPU cores: the synthetic world (runs/pretrain_indoor), then the synthetic world and the real HoloLens
# frames of ../shared/realdata mixed (runs/indoor_real); the result is shipped to runs/indoor_shipped.
#   bash pretrained/recipe_indoor.sh          (repository root; rerun it to resume after an interruption)
set -euo pipefail
cd "$(dirname "$0")/.."
python train.py --config configs/pretrain_indoor.py --workdir runs/pretrain_indoor
python train.py --config configs/indoor_real.py --workdir runs/indoor_real     # init_from=runs/pretrain_indoor
[ -e runs/indoor_shipped ] || python -m prjax.tools.ship --checkpoint runs/indoor_real --which latest \
  --out runs/indoor_shipped --config.model.inference_max_side=256 --command "bash pretrained/recipe_indoor.sh"
