#!/usr/bin/env bash
# Retrains the shipped simlpe_default.pt and echo_default.pt from a clean checkout, on CPU with one
# thread per run (docs/model.md "Shipped weights" has the recipe, the timings and the tables).
#
#   bash echo_model/weights/retrain.sh [OUT_DIR]      # run from the repository root; needs ../shared
#
# ECHO here = the previous ECHO network (the v3 lineage of docs/model.md, kept verbatim in git as
# PREV_ECHO below) + a per-person siMLPe path taken from the siMLPe run after epoch 31, blended by a
# learned per-frame/per-joint gate (path_gate) fitted on the training split. The siMLPe baseline is
# the same siMLPe run continued to 82 epochs (80.3 min), so it gets more CPU time than ECHO's whole lineage.
set -euo pipefail
OUT=${1:-/tmp/echo_retrain}
mkdir -p "$OUT"
PREV_ECHO_COMMIT=30fb5b8   # the echo_default.pt of the v3 lineage (27.9 min of CPU training)
DATA='sbu?split=train;synthetic?n=12&seed=11&duration=6'
AUG=(--speed 0.2 --root-shift 0.03 --text-dropout 0.3 --half --threads 1)
SIM=(--model simlpe --data "$DATA" --val 'sbu?split=val' --out "$OUT/simlpe.pt" --warmup 3 --decay 0.955 --lr 3e-4
     --ema 0.995 "${AUG[@]}" --keep-state)

git show "$PREV_ECHO_COMMIT:echo_model/weights/echo_default.pt" > "$OUT/echo_v3.pt"
# 1. siMLPe, 31 epochs (state kept so it can continue): this is ECHO's per-person path.
echo-hri train "${SIM[@]}" --epochs 31
cp "$OUT/simlpe.pt" "$OUT/simlpe_ep31.pt"
# 2. ECHO: v3 weights + that siMLPe path, only the gate trained (3 epochs).  3. siMLPe continued.
echo-hri train --model echo --data "$DATA" --val 'sbu?split=val' --out "$OUT/echo.pt" --epochs 3 \
    --init "$OUT/echo_v3.pt" --init-path "$OUT/simlpe_ep31.pt" --train-only path_gate --lr 0.05 --decay 0.6 --warmup 0 \
    --set use_dct=true --set simlpe_path=true --set simlpe_blocks=48 --set path_gate=true --set dropout=0.0 \
    --loss l2=true --loss int=0 --loss bone=0 "${AUG[@]}" &
echo-hri train "${SIM[@]}" --epochs "${SIMLPE_EPOCHS:-82}" --resume
wait
cp "$OUT/echo.pt" echo_model/weights/echo_default.pt
cp "$OUT/simlpe.pt" echo_model/weights/simlpe_default.pt
echo-hri eval --data 'sbu?split=val' --intent label --json "$OUT/val_label.json"
echo-hri eval --data 'sbu?split=val' --intent none --json "$OUT/val_none.json"
