#!/usr/bin/env bash
# Runs every fuzz target for SECONDS each (default 20) and prints one line per target: seconds,
# executions, crashes, corpus size. Exits non-zero if any target crashed (or timed out, or ran out
# of memory): the input is in fuzz/artifacts/<target>/, replay it with
#   cargo +nightly fuzz run <target> fuzz/artifacts/<target>/<file>
#
#   fuzz/run.sh [SECONDS]        e.g. fuzz/run.sh 480 for a longer run
#   fuzz/run.sh --build          only install cargo-fuzz and build (test.sh does this first,
#                                then fuzzes in its loopback-only network namespace)
#
# Needs a nightly toolchain (cargo fuzz builds with -Zsanitizer=address and libFuzzer); installs
# cargo-fuzz if it is missing. Without nightly it says so and runs the proptest fallback
# (tests/tests/fuzz_fallback.rs: the same entry points, random and mutated-valid inputs).
# New corpus entries accumulate in fuzz/corpus/<target>/ (not committed); the seeds are
# fuzz/seeds/<target>/ plus the shipped configs and field layouts.
set -euo pipefail
cd "$(dirname "$0")/.."
repo="$PWD"

build_only=0
secs="${1:-20}"
if [ "$secs" = --build ]; then
  build_only=1
elif ! [[ "$secs" =~ ^[0-9]+$ ]] || [ "$secs" -lt 1 ]; then
  echo "usage: fuzz/run.sh [SECONDS per target, default 20] | --build" >&2
  exit 2
fi
targets=(datagram config field_layout calibration dataset)
# The machine may be shared: no more than two compile jobs unless asked.
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"

if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "!! no nightly toolchain (rustup toolchain install nightly): cargo fuzz cannot run."
  echo "!! Running the proptest fallback instead (same entry points, no coverage guidance)."
  if [ "$build_only" = 1 ]; then
    exec cargo build --release -p phil-tests --tests
  fi
  exec cargo test --release -p phil-tests --test fuzz_fallback
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "== installing cargo-fuzz"
  cargo install cargo-fuzz --locked
fi

echo "== cargo +nightly fuzz build ($(cargo fuzz --version))"
cargo +nightly fuzz build
if [ "$build_only" = 1 ]; then
  exit 0
fi

# Largest input per target: a datagram a little over MAX_DATAGRAM_BYTES (so `oversized` is
# reached) plus the mode byte; text files up to 64 KiB (deep nesting needs length).
max_len() {
  case "$1" in
    datagram) echo 1300 ;;
    *) echo 65536 ;;
  esac
}
# A seed directory besides fuzz/seeds/<target>/, if any (see phil_fuzz::shipped_seed_dirs).
shipped() {
  case "$1" in
    config) echo "$repo/coproc/config" ;;
    field_layout) echo "$repo/coproc/fields" ;;
    *) echo "" ;;
  esac
}

logs="$repo/fuzz/target/logs"
mkdir -p "$logs"
failed=()
summary=()
for t in "${targets[@]}"; do
  corpus="$repo/fuzz/corpus/$t"
  artifacts="$repo/fuzz/artifacts/$t"
  mkdir -p "$corpus" "$artifacts"
  start="$logs/$t.start"
  touch "$start"
  dirs=("$corpus" "$repo/fuzz/seeds/$t")
  extra=$(shipped "$t")
  if [ -n "$extra" ]; then
    dirs+=("$extra")
  fi
  echo "== $t: ${secs} s"
  set +e
  # Stack: 2 MiB, what every thread phil spawns gets, rather than the main thread's 8 MiB, so
  # recursion that grows with the input overflows (and is caught) at a quarter of the depth.
  (
    ulimit -s 2048
    exec cargo +nightly fuzz run "$t" "${dirs[@]}" -- \
      -max_total_time="$secs" -timeout=10 -max_len="$(max_len "$t")" \
      -print_final_stats=1 -artifact_prefix="$artifacts/"
  ) >"$logs/$t.log" 2>&1
  rc=$?
  set -e
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$logs/$t.log" | tail -1)
  crashes=$(find "$artifacts" -type f -newer "$start" | wc -l)
  if [ "$rc" -ne 0 ] && [ "$crashes" -eq 0 ]; then
    crashes=1 # died without leaving an artifact (the log says why)
  fi
  line=$(printf '%-13s %5s s  %12s execs  %d crashes  corpus %d' "$t" "$secs" "${execs:-?}" \
    "$crashes" "$(find "$corpus" -type f | wc -l)")
  echo "$line"
  summary+=("$line")
  if [ "$crashes" -gt 0 ]; then
    failed+=("$t")
    echo "!! $t crashed (exit $rc); log: $logs/$t.log; new artifacts:"
    find "$artifacts" -type f -newer "$start" | sed 's/^/   /'
    grep -m1 -E 'panicked|ERROR: (libFuzzer|AddressSanitizer)|deadly signal|overflowed its stack' "$logs/$t.log" | sed 's/^/   /' || true
  fi
done

echo "== fuzz summary (${secs} s per target)"
printf '%s\n' "${summary[@]}"
if [ "${#failed[@]}" -gt 0 ]; then
  echo "!! crashes in: ${failed[*]} (inputs in fuzz/artifacts/<target>/)" >&2
  exit 1
fi
