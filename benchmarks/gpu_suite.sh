#!/usr/bin/env bash
# The GPU measurements reported in benchmarks/RESULTS.md, on one GPU, into one results folder.
#
#   bash benchmarks/gpu_suite.sh [DIR] [STEP ...]
#
# Run from the repository root. DIR is the results folder: default $OUT if set, else
# benchmarks/results/$(date +%F)-gpu (rename it to <date>-<card>, e.g. 2026-12-13-h200, when
# filing it). STEP is any of the following, in any order (default: all three, in this order):
#
#   throughput  benchmarks/throughput.py --batches 4096,16384 --variants bare,full --steps 100,
#               with the MuJoCo C + NumPy baseline in one process and in one process per core
#               (--mujoco-c --c-procs $(nproc)): env-steps/s, full/bare, full/C, compile times
#               -> throughput.json, throughput.log
#   profile     benchmarks/profile_step.py --batch 16384 --steps 20 (bare and full): kernels per
#               step, mean kernel time, device-busy fraction, top kernels
#               -> profile.json, profile.log (the traces stay in $TMPDIR/enac-jax-profile)
#   learning    benchmarks/learning.py --max-updates 6, twice on one persistent compile cache:
#               cold (the cache emptied first), then warm: time and rollouts until the σ = 0 RMS
#               ZMP error is half CTC alone's (with SET=sim.impl=warp: --ctc-last, so that Warp's
#               kernel compile is inside the clock) -> learning_cold.json/.log, learning_warm.json/.log;
#               LEARN_ARGS is added to learning.py's arguments (e.g. --no-sequential);
#               with LEARN_TRACED=1 also the same pair with --no-exported (the update traced in
#               every process, on a cache of its own) -> learning_traced_{cold,warm}.json/.log
#   solvers     (not in the default) per MJX solver setting of $SOLVERS (";"-separated sets of
#               --set overrides, "-" the config as it is; default: as is, sim.warmstart=false,
#               sim.ls_iterations=2, sim.ls_iterations=1): bare/full env-steps/s at 16384 and CTC
#               alone's table -> solverN.setting, solverN_throughput.json, solverN_ctc.json
#   walk        (not in the default) enac-jax walk on --config $WALK_CONFIG (default quick, the
#               CPU rows' config): ctc and stabilised, 20 steps, 32 seeds, --push-sweep; then the
#               nominal 50-step walk of both -> walk_{ctc,stabilised}[_nominal50].json
#   walktrain   (not in the default) enac-jax train --config walk with the overrides of
#               $WALK_TRAIN (space-separated KEY=VALUE; default: 8-step windows, batch 2048,
#               30 updates) into DIR/walk_run, then enac-jax walk
#               --controller learned and stabilised on the same held-out seeds (20 steps, 32
#               seeds) -> walk_train.log, walk_learned.json, walk_stabilised_walkcfg.json
#
#   compile     (not in the default) benchmarks/compile_time.py: the update's cold start (build,
#               trace + lower, XLA compile, call, HLO size) per XLA flag setting of $COMPILE_FLAGS
#               (";"-separated, "-" XLA's defaults; default
#               "-;--xla_gpu_enable_triton_gemm=false"), each in a fresh process with no cache
#               -> compile_time.json, compile_time.log
#   ctc         (not in the default) benchmarks/ctc_table.py --forms hybrid: CTC alone's table
#               (exact model and the default mismatch) -> ctc.json, ctc.log
#
# SET (space-separated KEY=VALUE) is passed as --set overrides to every step's commands, e.g.
# SET=sim.impl=warp for MJX's Warp backend (warp-lang importable); MUJOCO_C=0 leaves the MuJoCo C
# baseline out of the throughput step.
#
# Every step also leaves device.txt (GPU name, memory and clock from nvidia-smi, date, Python,
# XLA_FLAGS, git commit). Environment: CONFIG (default gpu: a config name or a YAML path),
# PYTHON (default python3), XLA_FLAGS (passed through; RESULTS uses XLA's default autotune level,
# i.e. XLA_FLAGS unset). A step that fails is reported and the others still run; the exit
# status is 1 if any step failed.
#
# The package must be importable (PYTHONPATH=$PWD on top of jax with CUDA, flax, optax,
# orbax-checkpoint, numpy, mujoco, mujoco-mjx, pyyaml, tqdm). Where the machine lacks the MuJoCo
# wheels: `../shared/tools/gpu_wheels.sh tqdm pyyaml`, run in the repository root on a machine with
# network access, puts them into .whl/ and prints the install line to run on the GPU machine,
# before this script.
set -uo pipefail

DIR=${1:-${OUT:-benchmarks/results/$(date +%F)-gpu}}
shift $(( $# > 0 ? 1 : 0 ))
STEPS=("$@")
[ ${#STEPS[@]} -eq 0 ] && STEPS=(throughput profile learning)
CONFIG=${CONFIG:-gpu}
PY=${PYTHON:-python3}
TMP=${TMPDIR:-/tmp}
export PYTHONUNBUFFERED=1
mkdir -p "$DIR" || exit 1

{
  nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,driver_version --format=csv,noheader
  date -u +%FT%TZ
  "$PY" --version
  echo "XLA_FLAGS=${XLA_FLAGS:-}"
  echo "config=$CONFIG"
  git rev-parse HEAD 2>/dev/null || echo "commit: (no git checkout)"
} > "$DIR/device.txt" 2>&1
cat "$DIR/device.txt"

# print the chosen fields of a result JSON (the full file stays in DIR)
show() { "$PY" -c 'import json, sys
d = json.load(open(sys.argv[1]))
print(sys.argv[1] + ": " + ", ".join(f"{k}={d.get(k)}" for k in sys.argv[2:]))' "$@"; }

SETS=(); for o in ${SET:-}; do SETS+=(--set "$o"); done
CARGS=(--mujoco-c --c-procs "$(nproc)"); [ "${MUJOCO_C:-1}" = 0 ] && CARGS=()

failed=0
step() {   # step NAME LOG COMMAND...: run, log stdout+stderr, report failure
  local name=$1 log=$2; shift 2
  echo "== $name ($(date -u +%T))"
  "$@" > "$log" 2>&1
  local rc=$?
  if [ $rc -ne 0 ]; then
    echo "!! $name failed (exit $rc); see $log"; tail -n 5 "$log"; failed=1; return 1
  fi
}

for s in "${STEPS[@]}"; do
  case $s in
    throughput)
      step throughput "$DIR/throughput.log" "$PY" benchmarks/throughput.py --config "$CONFIG" \
        "${SETS[@]}" --batches "${BATCHES:-4096,16384}" --variants bare,full --steps 100 \
        "${CARGS[@]}" --out "$DIR/throughput.json" \
        && grep -E '^(\||- )' "$DIR/throughput.log" ;;
    profile)
      rm -rf "$TMP/enac-jax-profile"
      step profile "$DIR/profile.log" "$PY" benchmarks/profile_step.py --config "$CONFIG" \
        --batch 16384 --steps 20 --variants bare,full --out "$TMP/enac-jax-profile" \
        && cp "$TMP/enac-jax-profile/profile.json" "$DIR/profile.json" \
        && grep -E 'env-steps/s' "$DIR/profile.log" ;;
    learning)
      # exported update (enac_jax.run.programs, the default), then with LEARN_TRACED=1 the
      # baseline that traces the update in every process (--no-exported), each on its own cache
      variants=(exported); [ "${LEARN_TRACED:-0}" = 1 ] && variants+=(traced)
      for v in "${variants[@]}"; do
        cache="$TMP/enac-jax-suite-cache-$v"; tag=""; flag=()
        [ $v = traced ] && { tag="traced_"; flag=(--no-exported); }
        # Warp: CTC alone after the updates, so that the kernel compile the two programs share
        # is inside the clock (CTC alone first would pay it outside)
        case " ${SET:-} " in *" sim.impl=warp "*) flag+=(--ctc-last) ;; esac
        rm -rf "$cache" "$cache-warp" "$cache-programs"
        for run in cold warm; do
          step "learning $v $run" "$DIR/learning_$tag$run.log" "$PY" benchmarks/learning.py \
            --config "$CONFIG" "${SETS[@]}" "${flag[@]}" ${LEARN_ARGS:-} --max-updates 6 --cache "$cache" \
            --out "$DIR/learning_$tag$run.json" \
            && show "$DIR/learning_$tag$run.json" ctc_rms_mm target_mm updates_to_target \
                 rollouts_to_target first_update_s update_s_median_warm time_to_target_s update_exported
        done
      done ;;
    solvers)
      # one MJX solver setting per SOLVERS item (";"-separated, each a space-separated list of
      # --set overrides on top of CONFIG; "-" = the config as it is): bare and full env-steps/s
      # at 16384 and CTC alone's table (hybrid form, exact model and the default mismatch), in
      # one process per setting and one compile cache for the table
      cache="$TMP/enac-jax-solver-cache"
      IFS=';' read -ra SETTINGS <<< "${SOLVERS:--;sim.warmstart=false;sim.ls_iterations=2;sim.ls_iterations=1}"
      i=0
      for setting in "${SETTINGS[@]}"; do
        sets=("${SETS[@]}"); [ "$setting" != "-" ] && for o in $setting; do sets+=(--set "$o"); done
        tag="solver$i"; i=$((i + 1))
        echo "$setting" > "$DIR/$tag.setting"
        step "solvers [$setting] throughput" "$DIR/${tag}_throughput.log" "$PY" benchmarks/throughput.py \
          --config "$CONFIG" "${sets[@]}" --batches 16384 --variants bare,full --steps 100 \
          --out "$DIR/${tag}_throughput.json" && grep -E '^\|' "$DIR/${tag}_throughput.log" | tail -n 2
        step "solvers [$setting] ctc" "$DIR/${tag}_ctc.log" env JAX_COMPILATION_CACHE_DIR="$cache" \
          "$PY" benchmarks/ctc_table.py --config "$CONFIG" "${sets[@]}" --forms hybrid \
          --out "$DIR/${tag}_ctc.json" && grep -E '^\| hybrid' "$DIR/${tag}_ctc.log"
      done ;;
    compile)
      step compile "$DIR/compile_time.log" "$PY" benchmarks/compile_time.py --config "$CONFIG" \
        "${SETS[@]}" "--flags=${COMPILE_FLAGS:--;--xla_gpu_enable_triton_gemm=false}" \
        --out "$DIR/compile_time.json" && grep -E '^\|' "$DIR/compile_time.log" ;;
    ctc)
      step ctc "$DIR/ctc.log" "$PY" benchmarks/ctc_table.py --config "$CONFIG" "${SETS[@]}" \
        --forms hybrid --out "$DIR/ctc.json" && grep -E '^\| hybrid' "$DIR/ctc.log" ;;
    walk)
      for ctl in ctc stabilised; do
        step "walk $ctl" "$DIR/walk_$ctl.log" sh -c "$PY -m enac_jax.cli walk --config \
          ${WALK_CONFIG:-quick} --controller $ctl --steps 20 --seeds 32 --push-sweep \
          > $DIR/walk_$ctl.json" \
          && show "$DIR/walk_$ctl.json" fell steps_completed_mean steps_completed_min \
               zmp_rms_x_mm zmp_rms_y_mm push_survived_ns push_survived_by_direction_ns walk_s seconds
        step "walk $ctl nominal 50" "$DIR/walk_${ctl}_nominal50.log" sh -c "$PY -m enac_jax.cli \
          walk --config ${WALK_CONFIG:-quick} --controller $ctl --steps 50 --seeds 1 --nominal \
          > $DIR/walk_${ctl}_nominal50.json" \
          && show "$DIR/walk_${ctl}_nominal50.json" fell steps_completed_min zmp_rms_x_mm \
               zmp_rms_y_mm walk_s seconds
      done ;;
    walktrain)
      sets=(); for o in ${WALK_TRAIN:-gait.window_steps=8 gait.n_steps=13 enac.batch_size=2048 \
        train.updates=30 train.checkpoint_every=10}; do
        sets+=(--set "$o"); done
      step "walk training" "$DIR/walk_train.log" "$PY" -m enac_jax.cli train --config walk \
        "${sets[@]}" --out "$DIR/walk_run" --overwrite --no-progress \
        && tail -n 3 "$DIR/walk_train.log"
      for ctl in learned stabilised; do
        tag=$ctl; [ $ctl = stabilised ] && tag=stabilised_walkcfg
        step "walk $ctl (walk run)" "$DIR/walk_$tag.log" sh -c "$PY -m enac_jax.cli walk \
          --run $DIR/walk_run --controller $ctl --steps 20 --seeds 32 > $DIR/walk_$tag.json" \
          && show "$DIR/walk_$tag.json" fell steps_completed_mean zmp_rms_x_mm zmp_rms_y_mm \
               cop_rms_x cop_rms_y walk_s seconds
      done ;;
    *)
      echo "!! unknown step '$s' (throughput, profile, learning, solvers, compile, ctc, walk, walktrain)"; failed=1 ;;
  esac
done
echo "== done ($(date -u +%T)): $DIR"
exit $failed
