#!/usr/bin/env bash
# The shipped outdoor model from nothing, in two resumable stages (pretrained/outdoor/MODEL.md), about 2 h 10 min
# on 2 CPU cores: the synthetic street world with the real PandaSet training frames 00000-00020 of
# ../shared/realdata mixed in, their forward LiDAR as target (runs/pretrain_outdoor, 1000 steps); then the same
# PandaSet frames from their spinning LiDAR's scans alone, 20 % of the points held out as the target
# (runs/outdoor_scans, 450 steps, the fine-tune config's 300 lengthened: lr x0.2 at steps 200 and 400,
# RESEARCH.md O14);
# the result is shipped to runs/outdoor_shipped, with pretrained/outdoor's read-out (RESEARCH.md O36: the network at
# three sizes, pulled to linear interpolation on flat triangles; inference settings, not trained).
#   bash pretrained/recipe_outdoor.sh          (repository root; rerun it to resume after an interruption)
set -euo pipefail
cd "$(dirname "$0")/.."
python train.py --config configs/pretrain_outdoor.py --workdir runs/pretrain_outdoor
python train.py --config configs/finetune_lidar.py --workdir runs/outdoor_scans --config.init_from=runs/pretrain_outdoor \
  --config.num_epochs=225
[ -e runs/outdoor_shipped ] || python -m prjax.tools.ship --checkpoint runs/outdoor_scans --which latest \
  --out runs/outdoor_shipped --command "bash pretrained/recipe_outdoor.sh" \
  --config.model.inference_scales='(0.75, 1.25)' --config.model.inference_flat_spread=0.2
