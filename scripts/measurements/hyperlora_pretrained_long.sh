#!/bin/bash
# A longer adaptation (--steps 1500, 5x the protocol's 300) on the same source, data and evaluation as
# hyperlora_pretrained_slot.sh, in its own work folder (steps are a setting). usage: JOBS LOG, or "page" to write it.
cd "$(dirname "$0")/../.." || exit 1
common=(--work runs/pixels/hyperlora_long --source runs/pixels/bench/runs/monolithic_s0
        --methods hyperlora,mt-lora,st-lora,full-ft --shots 1,5,10 --seeds 2 --steps 1500 --eval-episodes 10
        --side-eval-episodes 3 --workers 1 --collect-workers 1 --no-progress)
if [ "$1" = page ]; then
  OMP_NUM_THREADS=1 .venv/bin/hyperpolicy bench hyperlora "${common[@]}" --finished-only --docs docs/results \
    --name hyperlora_pretrained_long
else
  OMP_NUM_THREADS=1 .venv/bin/hyperpolicy bench hyperlora "${common[@]}" --only "$1" >> "$2" 2>&1
fi
