#!/usr/bin/env bash
# One prepared GPU script, sized for a single 10-minute command: the D/dx 20 cylinder runs with
# pseudo no-slip in the 10 D + 12 D x 20 D channel (blockage 0.05; the proper no-slip rows run on
# the CPU), then `jaxsph bench` on the GPU.
#
# A 2 D/U timing run first measures the seconds per step; each later stage runs only if its
# projected time fits what is left of BUDGET_S, so a stage is never killed half-way (a killed
# run returns nothing). Results land flat in $OUT (at most 8 files come back from the device):
# device.txt, log.txt, pseudo_re100.json, pseudo_re60.json, pseudo_re150.json, bench.json,
# bench.md.
#
#   bash experiments/device_session.sh               # on the device, from the repository root
#   DRY=1 OUT=/tmp/dry bash experiments/device_session.sh   # CPU rehearsal: D/dx 4, t/10, bench 2,500
set -uo pipefail
OUT=${OUT:?set OUT to the output folder}
BUDGET_S=${BUDGET_S:-540}
mkdir -p "$OUT"
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
START=$(date +%s)
WORK=$(mktemp -d)
exec > >(tee -a "$OUT/log.txt") 2>&1

if [[ ${DRY:-0} == 1 ]]; then RES=4 SCALE=10 BENCH_N=2500; else RES=20 SCALE=1 BENCH_N="40000 160000"; fi
CHANNEL=(--set resolution=$RES --set upstream=10 --set downstream=12 --set width=20
         --set snapshots=0 --set kick=1)

left() { echo $((BUDGET_S - ($(date +%s) - START))); }

{ nvidia-smi -L 2>/dev/null || echo "no nvidia-smi"
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$OUT/device.txt"
cat "$OUT/device.txt"

# cylinder RE T_END WINDOW NAME [--set K=V ...]: run it if its projected time fits, copy its
# summary to NAME.json
seconds_per_unit_time=""
cylinder() {
  local re=$1 t_end=$2 window=$3 name=$4 need
  shift 4
  t_end=$(python3 -c "print($t_end / $SCALE)")
  window=$(python3 -c "print($window / $SCALE)")
  need=$(python3 -c "print(int(${seconds_per_unit_time:-0} * $t_end * 1.15 + 30))")
  if (( need > $(left) )); then
    echo "skip $name: projected ${need} s, $(left) s left"
    return
  fi
  echo "run $name (Re $re, t_end $t_end, projected ${need} s, $(left) s left)"
  python3 -m jaxsph run cylinder "${CHANNEL[@]}" --set re="$re" --set t_end="$t_end" \
    --set average_window="$window" "$@" --out "$WORK/$name" --quiet
  cp "$WORK/$name/summary.json" "$OUT/$name.json"
  python3 - "$OUT/$name.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
m = s["metrics"]
print({k: s[k] for k in ("status", "steps", "particles", "wall_time_s", "run_time_s")},
      {k: m.get(k) for k in ("regime", "strouhal", "wake_length_over_d", "cd_mean",
                             "cl_amplitude", "fluid_particles_min", "fluid_particles_max")})
EOF
}

# timing: 2 D/U (about 190 steps at D/dx 20), compilation included
python3 -m jaxsph run cylinder "${CHANNEL[@]}" --set re=150 --set t_end=2 \
  --out "$WORK/timing" --quiet
seconds_per_unit_time=$(python3 -c "import json; s = json.load(open('$WORK/timing/summary.json'))
print(s['run_time_s'] / s['t_end'])")
echo "timing: ${seconds_per_unit_time} s per D/U"

# shedding triggered by the rotation pulse: t_end 45 with the last 20 D/U averaged gives St within
# 0.5 % of a 30 D/U window (docs/validation/cylinder.md, "The kick")
cylinder 100 45 20 pseudo_re100 --set no_slip=pseudo
cylinder 60 45 20 pseudo_re60 --set no_slip=pseudo
cylinder 150 45 20 pseudo_re150 --set no_slip=pseudo

if (( $(left) > 90 )); then
  timeout $(($(left) - 10)) python3 -m jaxsph bench --n $BENCH_N \
    --precision float64 float32 --out "$WORK/bench" \
    && cp "$WORK/bench/bench.json" "$WORK/bench/bench.md" "$OUT/"
fi
echo "done in $(($(date +%s) - START)) s"
