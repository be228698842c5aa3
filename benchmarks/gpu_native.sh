#!/usr/bin/env bash
# On a GPU host without internet access (wheels carried in .whl/, numba in .numba/; see
# benchmarks/gpu_setup.sh): the native backend on all host cores. numba and the MuJoCo wheels do not
# fit one 64 MiB transfer: bring .numba/ in a first command (`source benchmarks/gpu_setup.sh`
# installs it into /tmp/site), then .whl/ in the next one on the same host, which runs this:
#   bash benchmarks/gpu_native.sh PART...
# PART: speed   benchmarks/native_speed.py at one lane per core on every core, and on one core
#       table1  the Table 1 protocol (27 experiments, success + 20 trials or give up at 250) natively,
#               timed; its run directory (snapshots but the final ones left out) as table1.tgz
#       agree   the same 27 experiments x 10 seeds with the stop rules of reports/tables_gpu
#               (50 after success, 250 without), capped at that run's 150,500 learning steps per
#               lane: the native side of the backend agreement study; agree.tgz
#       crossover  MJX-JAX on the GPU at 256, 384 and 512 lanes (benchmarks/pipeline_speed.py), the
#               GPU side of `auto`'s crossover with the native rate of `speed` on the same host
#       ablation   analysis/ablation.py's settings named in $ABLATION (default: all) of Table $TABLE
#               (default 1) on every core; their run directories (final snapshots only) as
#               ablation.tgz (Table 1) or ablation_table2.tgz
set -uo pipefail
source benchmarks/gpu_setup.sh
cores=$(nproc)
T1="sweeps/table1_straight.toml --backend native --quiet"
pack() {  # run directory $1 -> $OUT/$2.tgz, without the every-50-trials snapshots
  tar -czf "$OUT/$2.tgz" -C runs --exclude "$1/snapshots/*/trial_*" --exclude "$1/checkpoints" "$1"
}
for part in "$@"; do
  echo "== $part $(date -u +%FT%TZ) $(git describe --always --dirty 2>/dev/null)"
  case $part in
    speed)
      python3 benchmarks/native_speed.py --workers "$cores" --lanes-per-worker 1 --steps 500 \
        --json "$OUT/native_speed_${cores}.json" 2>&1 | quiet | tail -8
      python3 benchmarks/native_speed.py --steps 500 --json "$OUT/native_speed_1.json" 2>&1 | quiet | tail -4 ;;
    table1)
      rm -rf runs/t1native
      /usr/bin/time -f "wall %e s, max RSS %M kB" python3 -m cpgjax.cli sweep $T1 --out runs/t1native \
        --set trial.trials_after_success=20 --set trial.max_trials_without_success=250 2>&1 | quiet | tail -3
      pack t1native table1 ;;
    agree)
      /usr/bin/time -f "wall %e s, max RSS %M kB" python3 -m cpgjax.cli sweep $T1 --out runs/t1native_x10 \
        --set sweep.seeds=10 --set trial.trials_after_success=50 --set trial.max_trials_without_success=250 \
        --max-steps 150500 --chunk-steps 500 --finish 2>&1 | quiet | tail -3
      pack t1native_x10 agree ;;
    crossover)
      python3 benchmarks/pipeline_speed.py --batches 256,384,512 --steps 200 --repeats 2 --no-bare \
        --json "$OUT/crossover_mjx_jax.json" 2>&1 | quiet | tail -8 ;;
    ablation)
      # shellcheck disable=SC2086
      ab=ablation; [ "${TABLE:-1}" = 2 ] && ab=ablation_table2
      python3 -m analysis.ablation run ${ABLATION:-} --table "${TABLE:-1}" --out runs/$ab --processes "$cores" 2>&1 | quiet | tail -20
      tar -czf "$OUT/$ab.tgz" -C runs --exclude "$ab/*/snapshots/*/trial_*" \
        --exclude "$ab/*/snapshots/*/last.npz" --exclude "$ab/*/checkpoints" $ab ;;
    *) echo "unknown part $part" >&2; exit 2 ;;
  esac
done
ls -la "$OUT"
