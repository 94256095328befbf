#!/bin/bash
# One slot of the HyperLoRA rerun (issue 25, section 3): bench hyperlora --only JOBS on the shared work folder.
# usage: scripts/measurements/hyperlora_pretrained_slot.sh JOBS LOG
cd "$(dirname "$0")/../.." || exit 1
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/hyperpolicy bench hyperlora --work runs/pixels/hyperlora \
  --source runs/pixels/bench/runs/monolithic_s0 --methods hyperlora,mt-lora,st-lora,full-ft --shots 1,5,10 --seeds 2 \
  --eval-episodes 10 --side-eval-episodes 3 --workers 1 --collect-workers 1 --no-progress --only "$1" >> "$2" 2>&1
