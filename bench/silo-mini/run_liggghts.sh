#!/usr/bin/env bash
# silo-mini in LIGGGHTS, for a side-by-side comparison with `cargo run --release --example
# silo_mini`: prints the same `name = value` lines (Q_kg_s, Q_over_beverloo, rho_b_kg_m3,
# particle_steps_per_s, wall_s, nprocs) and the run's folder.
#
#   bench/silo-mini/run_liggghts.sh [NPROCS [OUTDIR]]
#
# NPROCS: 1 (one process, pinned to core 0) or more (MPI, one process per core). OUTDIR: a new
# temporary folder unless given. Installs the Debian package `liggghts` when it is missing
# (needs root). One process takes about two minutes on a recent core.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
np=${1:-1}
case "$np" in
  ''|*[!0-9]*|0) echo "run_liggghts.sh: NPROCS must be a whole number >= 1, got '$np'" >&2; exit 2 ;;
esac
out=${2:-$(mktemp -d -t silo-mini-liggghts.XXXXXX)}
if ! command -v liggghts >/dev/null; then
  echo "installing the Debian package liggghts" >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liggghts >/dev/null
fi
mkdir -p "$out"
out=$(cd "$out" && pwd)
cp "$here/data.silo" "$here/bottom_annulus.stl" "$here/in.silo_liggghts" "$out/"
cd "$out"
if [ "$np" = 1 ]; then
  OMP_NUM_THREADS=1 taskset -c 0 liggghts -in in.silo_liggghts -log log.liggghts > stdout.txt 2>&1
else
  OMP_NUM_THREADS=1 mpirun -np "$np" --allow-run-as-root --bind-to core -x OMP_NUM_THREADS \
    liggghts -in in.silo_liggghts -log log.liggghts > stdout.txt 2>&1
fi
python3 "$here/liggghts_summary.py" "$out"
echo "run folder: $out"
