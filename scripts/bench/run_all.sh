#!/usr/bin/env bash
# Regenerate every benchmark of docs/benchmarks.md from scratch, then the page itself.
#
#   scripts/bench/run_all.sh                 # 50 seeds, 2 workers: the seed matrix 4-5 min on 2
#                                            # cores; the end-to-end rows add more (.svo2 4 x 30
#                                            # frames alone: 112 CPU s, 2026-12-17)
#   BENCH_SEEDS=8 scripts/bench/run_all.sh   # a quick look (the page then says 8 seeds)
#
# Stages: machine info; the seed matrix (Hydra multirun of scripts/bench/seed_job.py, joblib
# launcher); speed and scaling (scripts/bench/speed.py, sequential: graph sizes and the
# end-to-end CLI rows); stereo depth (scripts/bench/stereo_depth.py); the report
# (scripts/bench/report.py -> docs/benchmarks.md, docs/img/bench_*.png). Outputs: $BENCH_OUT
# (default outputs/bench), not committed.
set -euo pipefail
cd "$(dirname "$0")/../.."

OUT=${BENCH_OUT:-outputs/bench}
SEEDS=${BENCH_SEEDS:-50}
JOBS=${BENCH_JOBS:-2}
UV=${UV:-uv}
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1  # threaded BLAS makes L-BFGS-B 10x slower here

mkdir -p "$OUT"
rm -rf "$OUT/seeds" "$OUT/hydra"
now() { date +%s.%N; }
t0=$(now)
$UV run python scripts/bench/report.py machine "$OUT/machine.json"
$UV run python scripts/bench/seed_job.py -m "seed=range(0,$SEEDS)" hydra/launcher=joblib \
    "hydra.launcher.n_jobs=$JOBS" "out_dir=$OUT" 2>&1 | { grep -v '^\[' || true; } | tee "$OUT/seeds.log"
t1=$(now)
$UV run python scripts/bench/speed.py --out "$OUT" 2>&1 | tee "$OUT/speed.log"
$UV run python scripts/bench/stereo_depth.py --out "$OUT" --seed 0 1 2 --frames 2 2>&1 | tee "$OUT/stereo_depth.log"
t2=$(now)
$UV run python - "$OUT" "$t0" "$t1" "$t2" "$SEEDS" "$JOBS" <<'EOF'
import json, os, sys, tempfile
out, t0, t1, t2, seeds, jobs = sys.argv[1], *map(float, sys.argv[2:5]), *sys.argv[5:7]
cmd = "scripts/bench/run_all.sh" + (f"  # BENCH_SEEDS={seeds}" if seeds != "50" else "")
info = {
    "command": cmd,
    "seed_matrix_command": f"uv run python scripts/bench/seed_job.py -m 'seed=range(0,{seeds})' "
    f"hydra/launcher=joblib hydra.launcher.n_jobs={jobs} out_dir={out}",
    "speed_command": f"uv run python scripts/bench/speed.py --out {out}",
    "stages_s": {"seed matrix": t1 - t0, "speed": t2 - t1},
    "wall_s": t2 - t0,
}
fd, tmp = tempfile.mkstemp(dir=out)
with os.fdopen(fd, "w") as f:
    json.dump(info, f, indent=1)
os.chmod(tmp, 0o644)
os.replace(tmp, os.path.join(out, "run_info.json"))
EOF
$UV run python scripts/bench/report.py --out "$OUT" --doc docs/benchmarks.md
echo "wall $(echo "$(now) - $t0" | bc) s; docs/benchmarks.md written"
