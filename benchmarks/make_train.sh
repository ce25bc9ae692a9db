#!/usr/bin/env bash
# The `make train` row of benchmarks/RESULTS.md: `make train` and `make eval` timed in a fresh
# clone of this checkout, with an empty compile cache.
#
#   bash benchmarks/make_train.sh [DIR]
#
# Run from the repository root. DIR (default: a new temporary folder) receives the clone, the
# empty compile cache and make_train.json (seconds of `make train` and `make eval`, the compile and
# update times train printed, the commit, nproc, and the learned and CTC-alone σ = 0 RMS ZMP error
# of `make eval`). The compile cache is ENAC_JAX_CACHE_DIR pointed at DIR/cache: without that, the
# clone would load the user cache (~/.cache/enac-jax) that every clone and earlier run shares,
# and the time would not be a cold one. The clone's .venv is set up first (`make .venv/.installed`,
# not timed: it is the same for every config).
set -euo pipefail

SRC=$(pwd)
DIR=${1:-$(mktemp -d)}
mkdir -p "$DIR"
DIR=$(cd "$DIR" && pwd)
rm -rf "$DIR/clone" "$DIR/cache"
git clone -q "$SRC" "$DIR/clone"
mkdir -p "$DIR/cache"
cd "$DIR/clone"
echo "setting up $DIR/clone/.venv (not timed)" >&2
make -s .venv/.installed >&2
export ENAC_JAX_CACHE_DIR="$DIR/cache"
t0=$(date +%s.%N)
make -s train 2> "$DIR/train.log"
t1=$(date +%s.%N)
make -s eval > "$DIR/eval.json" 2> "$DIR/eval.log"
t2=$(date +%s.%N)
.venv/bin/python - "$DIR" "$t0" "$t1" "$t2" <<'EOF'
import json, os, re, subprocess, sys
d, t0, t1, t2 = sys.argv[1], *map(float, sys.argv[2:])
text = open(os.path.join(d, "eval.json")).read()
ev = json.loads(text[text.index("{"):])          # make's own echo line may come first
log = open(os.path.join(d, "train.log")).read().replace("\r", "\n")
compile_s = re.findall(r"compiling[^\n]*?: (\d+):(\d+)", log)
out = dict(
    commit=subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
    nproc=os.cpu_count(), make_train_s=round(t1 - t0, 1), make_eval_s=round(t2 - t1, 1),
    compile_shown_s=(int(compile_s[-1][0]) * 60 + int(compile_s[-1][1])) if compile_s else None,
    learned_zmp_rms_mm=ev["zmp_rms_mm"], ctc_zmp_rms_mm=ev["ctc_only"]["zmp_rms_mm"],
    ratio=ev["zmp_rms_mm"] / ev["ctc_only"]["zmp_rms_mm"], fell=ev["fell"])
json.dump(out, open(os.path.join(d, "make_train.json"), "w"), indent=1)
print(json.dumps(out, indent=1))
EOF
