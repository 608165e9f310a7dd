#!/usr/bin/env bash
# Run one libFuzzer target for a while: run.sh BINARY SEED_DIR WORK_DIR [SECONDS]
# New inputs go to WORK_DIR (the checked-in seeds stay as they are); a crash
# leaves its input there as crash-* and fails the run.
set -euo pipefail
bin=$1 seeds=$2 work=$3 seconds=${4:-10}
mkdir -p "$work"
exec "$bin" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
  -artifact_prefix="$work/" "$work" "$seeds"
