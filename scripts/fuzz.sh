#!/usr/bin/env bash
# Runs each cargo-fuzz target of fluxcal for a bounded time (not part of CI).
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
#
# Default 600 s per target, all targets. Needs cargo-fuzz
# (`cargo install cargo-fuzz`); cargo fuzz uses nightly-only compiler flags,
# which RUSTC_BOOTSTRAP=1 enables on a stable toolchain. The corpus grows in
# fuzz/corpus/TARGET (seeded from fuzz/seeds); a crashing input is written to
# fuzz/artifacts/TARGET/. Copy each into tests/fuzz_regressions/ (csv/ for
# csv_reader and fit_csv, calibration_file/ for calibration_file) so that
# `cargo test` replays it. Exits non-zero if any target found a crash.
set -euo pipefail
cd "$(dirname "$0")/../crates/fluxcal/fuzz"
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(csv_reader calibration_file fit_csv)
export RUSTC_BOOTSTRAP=1
# libFuzzer's -detect_leaks=0 (below) stops per-input leak checks, but ASan's
# own check at exit still reports the 48-byte handle of the CSV reader's
# scoped thread and marks the run as a crash (artifact: the empty input).
export ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}detect_leaks=0"
command -v cargo-fuzz >/dev/null || { echo "cargo-fuzz is missing: cargo install cargo-fuzz" >&2; exit 2; }
status=0
for t in "${targets[@]}"; do
  case $t in
    calibration_file) seeds=seeds/calibration_file; maxlen=16384 ;;
    *) seeds=seeds/csv; maxlen=8192 ;;
  esac
  mkdir -p "corpus/$t"
  cp -n "$seeds"/* "corpus/$t/" 2>/dev/null || true
  log="corpus/$t.log"
  echo "== $t: ${secs}s, log $log"
  # -a: debug assertions, so integer overflow panics instead of wrapping.
  # -detect_leaks=0: LeakSanitizer reports the thread-local channel context
  # (112 bytes) of the CSV reader's scoped worker thread, whose TLS
  # destructors can still be running when the scope has joined it; a leak is
  # not a crash here, and memory growth is caught by -rss_limit_mb.
  if cargo fuzz run -a "$t" "corpus/$t" -- \
      -max_total_time="$secs" -max_len="$maxlen" -timeout=10 -rss_limit_mb=2048 \
      -detect_leaks=0 \
      -print_final_stats=1 >"$log" 2>&1; then
    result=ok
  else
    result=CRASH; status=1
  fi
  runs=$(grep -o 'Done [0-9]* runs' "$log" | tail -1 | grep -o '[0-9]*' || echo '?')
  files=$(find "corpus/$t" -type f | wc -l)
  bytes=$(du -sb "corpus/$t" | cut -f1)
  echo "   $t: $result, $runs executions, corpus $files files ($bytes bytes)"
  if [ $result = CRASH ]; then
    grep -E 'panicked|ERROR|Test unit written' "$log" | head -5
  fi
done
exit $status
