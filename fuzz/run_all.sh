#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 600) each, from the seeds in seeds/ (new inputs go to corpus/, not committed).
# cargo-fuzz needs a nightly toolchain; on a stable one, RUSTC_BOOTSTRAP=1 unlocks the same
# flags (this is how the figures in docs/PERFORMANCE.md were made).
set -euo pipefail
cd "$(dirname "$0")"
secs="${1:-600}"
for t in aedat4 evt npz npy mano; do
  mkdir -p "corpus/$t"
  RUSTC_BOOTSTRAP=1 cargo fuzz run "$t" "corpus/$t" "seeds/$t" -- -max_total_time="$secs" -rss_limit_mb=4096 2>&1 | tail -n 3 | tee "last_run_$t.txt"
done
