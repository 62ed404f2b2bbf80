#!/usr/bin/env bash
# One prepared GPU script, sized for a single 10-minute command: the D/dx 20 shedding rows of
# the cylinder's headline table that docs/figures/headline/ does not hold yet
# (experiments/validation/headline.py: the 10 D + 12 D x 20 D channel, blockage 0.05, the
# default numerics), the Re derivatives of the shedding St and drag
# (experiments/studies/shedding_sensitivity.py), then `jaxsph bench` on the GPU.
#
# A 2 D/U timing run first measures the seconds per step; each later row runs only if its
# projected time fits what is left of BUDGET_S, so a row is never killed half-way (a killed
# run returns nothing). Results land flat in $OUT (at most 8 files come back from the device):
# device.txt, log.txt, dx20_re{100,150,60,80}.json, shedding_sensitivity.json, bench.json,
# bench.md (what finds no time left is skipped): the records go into docs/figures/headline/
# and docs/figures/ as they are.
#
#   bash experiments/device_session.sh               # on the device, from the repository root
#   DRY=1 OUT=/tmp/dry bash experiments/device_session.sh   # CPU rehearsal: headline --quick, bench 2,500
set -uo pipefail
OUT=${OUT:?set OUT to the output folder}
BUDGET_S=${BUDGET_S:-540}
mkdir -p "$OUT"
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
START=$(date +%s)
WORK=$(mktemp -d)
exec > >(tee -a "$OUT/log.txt") 2>&1

if [[ ${DRY:-0} == 1 ]]; then RES=5 QUICK=(--quick) BENCH_N=2500; else RES=20 QUICK=() BENCH_N="40000 160000"; fi

left() { echo $((BUDGET_S - ($(date +%s) - START))); }

{ nvidia-smi -L 2>/dev/null || echo "no nvidia-smi"
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$OUT/device.txt"
cat "$OUT/device.txt"

# headline RE T_END: the D/dx 20 row at RE (its t_end is T_END; --quick: 4) if its projected
# time fits, stored as $OUT/dx20_reRE.json
seconds_per_unit_time=""
headline() {
  local re=$1 t_end=$2 need
  if [[ -e docs/figures/headline/dx20_re$re.json && ${DRY:-0} != 1 ]]; then
    echo "skip Re $re: stored"
    return
  fi
  (( ${#QUICK[@]} )) && t_end=4
  need=$(python3 -c "print(int(${seconds_per_unit_time:-0} * $t_end * 1.15 + 60))")
  if (( need > $(left) )); then
    echo "skip Re $re: projected ${need} s, $(left) s left"
    return
  fi
  echo "run Re $re (t_end $t_end, projected ${need} s, $(left) s left)"
  python3 experiments/validation/headline.py run --resolution 20 --re "$re" "${QUICK[@]}" \
    --store "$OUT" --runs "$WORK/runs" --csv "$WORK/table.csv" --figure "$WORK/table.png" \
    --checkpoint-every 0
}

# timing: 2 D/U (about 190 steps at D/dx 20), compilation included
python3 -m jaxsph run cylinder --set resolution=$RES --set upstream=10 --set downstream=12 \
  --set width=20 --set snapshots=0 --set kick=1 --set re=150 --set t_end=2 \
  --out "$WORK/timing" --quiet
seconds_per_unit_time=$(python3 -c "import json; s = json.load(open('$WORK/timing/summary.json'))
print(s['run_time_s'] / s['t_end'])")
echo "timing: ${seconds_per_unit_time} s per D/U"

# the rows' own t_end (headline.ROWS): Re 100 to 60, Re 150 to 45, Re 60 to 70, Re 80 to 45
# (the steady rows, Re 20 and 40, ran on the CPU)
headline 100 60
headline 150 45
headline 60 70
headline 80 45

# the ensemble slope against a sweep (Re 80-120) at D/dx 10; its record is written whole
if (( $(left) > 240 )); then
  timeout $(($(left) - 100)) python3 experiments/studies/shedding_sensitivity.py --wrt re \
    --repeats 6 --sweep-repeats 4 "${QUICK[@]}" --out "$OUT/shedding_sensitivity.json"
fi

if (( $(left) > 90 )); then
  timeout $(($(left) - 10)) python3 -m jaxsph bench --n $BENCH_N \
    --precision float64 float32 --out "$WORK/bench" \
    && cp "$WORK/bench/bench.json" "$WORK/bench/bench.md" "$OUT/"
fi
echo "done in $(($(date +%s) - START)) s"
