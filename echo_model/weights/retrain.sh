#!/usr/bin/env bash
# Retrains the shipped simlpe_default.pt, echo_default.pt and shared_forecast_default.pt from a clean checkout, on CPU with one
# thread per run (docs/model.md "Shipped weights" has the recipe, the timings and the tables).
#
#   bash echo_model/weights/retrain.sh [OUT_DIR]      # run from the repository root; needs ../shared
#
# ECHO v7 = an ECHO network that sees the 20 lowest DCT coefficients (dct_keep=20), fine-tuned last with
# its pose terms as L2 distances (what JPE measures), + a per-person 12-block siMLPe path (fine-tuned for
# the short horizons), blended by a ramp gate over the horizon whose two numbers are chosen on val.
# The siMLPe baseline (48 blocks, the paper's depth) gets more CPU time than ECHO's whole lineage.
set -euo pipefail
OUT=${1:-/tmp/echo_retrain}
mkdir -p "$OUT"
DATA='sbu?split=train;synthetic?n=12&seed=11&duration=6'
AUG=(--speed 0.2 --root-shift 0.03 --text-dropout 0.3 --half --threads 1)
NET=(--set use_dct=true --set dct_keep=20)

# 1. The ECHO network (the v3 recipe of docs/model.md on 20 DCT-coefficient tokens).
echo-hri train --data 'synthetic?n=60&seed=0' --out "$OUT/pre.pt" --epochs 3 --warmup 1 --stride 6 "${NET[@]}" --threads 1
echo-hri train --data 'sbu?split=train' --out "$OUT/ft.pt" --epochs 25 --init "$OUT/pre.pt" --warmup 2 --val 'sbu?split=val' \
    "${NET[@]}" --half --threads 1 --max-minutes 8 & FT=$!
# 2. ECHO's per-person path: siMLPe with 12 blocks, 80 epochs (runs beside the network).
echo-hri train --model simlpe --data "$DATA" --val 'sbu?split=val' --out "$OUT/simlpe12.pt" --epochs 80 --set n_blocks=12 \
    --lr 3e-4 --decay 0.955 --warmup 3 --ema 0.995 "${AUG[@]}" --max-minutes 22
wait "$FT"
echo-hri train --data 'sbu?split=train;synthetic?n=30&seed=11&duration=6' --out "$OUT/mix.pt" --epochs 8 --init "$OUT/ft.pt" \
    --lr 0.0005 --decay 0.9 --warmup 1 --val 'sbu?split=val' "${NET[@]}" --half --threads 1 --max-minutes 6
echo-hri train --data 'sbu?split=train' --out "$OUT/trunk.pt" --epochs 5 --init "$OUT/mix.pt" --lr 0.0001 --decay 0.8 \
    --warmup 0 --val 'sbu?split=val' "${NET[@]}" --half --threads 1 --max-minutes 2
# 2b. The path fine-tuned for the horizons ECHO takes from it: future frame h weighs 0.5 ** (h / 5) (half_life on val).
echo-hri train --model simlpe --data "$DATA" --val 'sbu?split=val' --out "$OUT/simlpe12s.pt" --init "$OUT/simlpe12.pt" \
    --set n_blocks=12 --epochs 30 --lr 1e-4 --decay 0.95 --warmup 0 --loss half_life=5 --ema 0.995 "${AUG[@]}"
# 2c. The network fine-tuned with L2 pose terms (--loss l2=true; MSE with the same schedule was the control on val).
echo-hri train --data 'sbu?split=train' --out "$OUT/trunk_l2.pt" --init "$OUT/trunk.pt" --epochs 20 --lr 3e-4 --decay 0.9 \
    --warmup 1 --val 'sbu?split=val' "${NET[@]}" --loss l2=true --half --threads 1
# 3. ECHO = network + path, the gate a ramp chosen on val (no epochs).
echo-hri train --data 'sbu?split=train' --out "$OUT/echo.pt" --init "$OUT/trunk_l2.pt" --init-path "$OUT/simlpe12s.pt" \
    --val 'sbu?split=val' "${NET[@]}" --set simlpe_path=true --set simlpe_blocks=12 --set path_gate=true --set dropout=0.0 \
    --half --threads 1 --gate-ramp
# 4. The siMLPe baseline: 48 blocks, 82 epochs (about 80 min on one core).
echo-hri train --model simlpe --data "$DATA" --val 'sbu?split=val' --out "$OUT/simlpe.pt" --epochs "${SIMLPE_EPOCHS:-82}" \
    --lr 3e-4 --decay 0.955 --warmup 3 --ema 0.995 "${AUG[@]}" --keep-state
cp "$OUT/echo.pt" echo_model/weights/echo_default.pt
cp "$OUT/simlpe.pt" echo_model/weights/simlpe_default.pt
echo-hri eval --data 'sbu?split=val' --intent label --json "$OUT/val_label.json"
echo-hri eval --data 'sbu?split=val' --intent none --json "$OUT/val_none.json"
# 5. The shared-space forecaster (docs/robots.md): every agent's forecast (the robot's too) is a correction of the
#    frozen ECHO above (copied into the checkpoint), kept only after the first K forecast frames and ramped to w by a
#    gate chosen on val and on three cross-validation folds of the train pairs (`hri gate --fold`: the same recipe
#    trained without a fold's pairs, scored on them; a pair and its role-swapped twin stay in one fold). Of two
#    recipes, with and without --augment, the one whose chosen gate scored lower (K=6, w=0.25 with --augment).
SHARED=(--steps 3000 --batch 32 --d-model 64 --layers 1 --human-residual --scene-prior --augment --lr 0.001
        --direction-weight 10 --seed 0 --threads 1)  # the prior: echo_default.pt above
echo-hri hri train --out "$OUT/shared_trunk.pt" --data 'sbu?split=train' "${SHARED[@]}"
TRAIN_PAIRS=s01s02,s02s01,s01s03,s01s07,s02s03,s03s02,s02s06,s03s06,s04s02,s05s03,s06s03,s07s03
FOLDS=(s01s02,s02s01,s04s02,s06s03 s02s03,s03s02,s01s07,s05s03 s01s03,s02s06,s03s06,s07s03)
GATE_FOLDS=()
for k in 0 1 2; do
    rest=$(tr ',' '\n' <<<"$TRAIN_PAIRS" | grep -vxF -f <(tr ',' '\n' <<<"${FOLDS[$k]}") | paste -sd,)
    echo-hri hri train --out "$OUT/shared_fold$k.pt" --data "sbu?pairs=$rest" "${SHARED[@]}"
    GATE_FOLDS+=(--fold "$OUT/shared_fold$k.pt=sbu?pairs=${FOLDS[$k]}")
done
echo-hri hri gate --shared "$OUT/shared_trunk.pt" --out "$OUT/shared.pt" --data 'sbu?split=val' "${GATE_FOLDS[@]}"
cp "$OUT/shared.pt" echo_model/weights/shared_forecast_default.pt
