#!/usr/bin/env bash
# Retrains the shipped simlpe_default.pt and echo_default.pt from a clean checkout, on CPU with one
# thread per run (docs/model.md "Shipped weights" has the recipe, the timings and the tables).
#
#   bash echo_model/weights/retrain.sh [OUT_DIR]      # run from the repository root; needs ../shared
#
# ECHO here = an ECHO network trained by the v3 recipe of docs/model.md (step 0) + a per-person siMLPe path taken from the siMLPe run after epoch 31, blended by a
# learned per-frame/per-joint gate (path_gate) fitted on the training split. The siMLPe baseline is
# the same siMLPe run continued to 82 epochs (80.3 min), so it gets more CPU time than ECHO's whole lineage.
set -euo pipefail
OUT=${1:-/tmp/echo_retrain}
mkdir -p "$OUT"
DATA='sbu?split=train;synthetic?n=12&seed=11&duration=6'
AUG=(--speed 0.2 --root-shift 0.03 --text-dropout 0.3 --half --threads 1)
SIM=(--model simlpe --data "$DATA" --val 'sbu?split=val' --out "$OUT/simlpe.pt" --warmup 3 --decay 0.955 --lr 3e-4
     --ema 0.995 "${AUG[@]}" --keep-state)

# 0. The ECHO network (the v3 recipe of docs/model.md; the shipped one ran these with --threads 2).
echo-hri train --data 'synthetic?n=60&seed=0' --out "$OUT/pre.pt" --epochs 3 --warmup 1 --stride 6 --set use_dct=true --threads 1
echo-hri train --data 'sbu?split=train' --out "$OUT/ft.pt" --epochs 25 --init "$OUT/pre.pt" --warmup 2 --val 'sbu?split=val' \
    --set use_dct=true --half --threads 1 --max-minutes 8
echo-hri train --data 'sbu?split=train;synthetic?n=30&seed=11&duration=6' --out "$OUT/mix.pt" --epochs 8 --init "$OUT/ft.pt" \
    --lr 0.0005 --decay 0.9 --warmup 1 --val 'sbu?split=val' --set use_dct=true --half --threads 1 --max-minutes 6
echo-hri train --data 'sbu?split=train' --out "$OUT/echo_v3.pt" --epochs 5 --init "$OUT/mix.pt" --lr 0.0001 --decay 0.8 \
    --warmup 0 --val 'sbu?split=val' --set use_dct=true --half --threads 1 --max-minutes 2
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
