#!/usr/bin/env bash
# The robot-network tools on the roboRIO's architecture, built and run on an x86-64 machine:
#
#   1. installs the 32-bit ARM cross toolchain and qemu-user if missing (gcc-arm-linux-gnueabi,
#      libc6-dev-armel-cross, qemu-user; apt-get, as root) and nightly's rust-src: rustup has no
#      standard library for arm-unknown-linux-gnueabi here, so it is built from source
#      (`-Z build-std`), as rio-client/PORTABILITY.md describes;
#   2. cross-builds `phil-latency` and `phil-netem` (crate tools/net, which needs nothing of the
#      co-processor service) for arm-unknown-linux-gnueabi, the target deploy/rio.sh uses;
#   3. runs the phil-wire and phil-rio tests for that target under qemu-arm;
#   4. in a network namespace with loopback only: the x86 `phil-coproc` service, the ARM
#      `phil-netem` in front of it (1 ms each way) and the ARM `phil-latency` probing through it,
#      both under qemu-arm; checks every probe was answered and the offset (0 on one host) was
#      found within 500 µs, and prints the figures.
#
# Usage: tests/roborio.sh (test.sh calls it, after `cargo build --release --workspace --bins`).
# The cross build goes to $PHIL_ROBORIO_TARGET_DIR (default target/roborio).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$PWD"
TARGET=arm-unknown-linux-gnueabi
SYSROOT=/usr/arm-linux-gnueabi
export CARGO_TARGET_DIR="${PHIL_ROBORIO_TARGET_DIR:-$REPO/target/roborio}"
OUT="$CARGO_TARGET_DIR/$TARGET/release"
START=$SECONDS

phase() { echo "== roborio: $* ($((SECONDS - START)) s)"; }

phase "Debian packages (32-bit ARM cross toolchain, qemu-user)"
need=()
for pkg in gcc-arm-linux-gnueabi libc6-dev-armel-cross qemu-user iproute2; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ "${#need[@]}" -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "error: missing ${need[*]}; as root: apt-get install ${need[*]}" >&2
    exit 1
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi
if ! rustup +nightly component list --installed 2>/dev/null | grep -qx rust-src; then
  rustup component add rust-src --toolchain nightly
fi

phase "cross build (nightly -Z build-std, release, $TARGET, into $CARGO_TARGET_DIR)"
export CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABI_LINKER=arm-linux-gnueabi-gcc
cargo +nightly build -Z build-std --release --target "$TARGET" -p phil-net --bins
file "$OUT/phil-latency" | sed 's/, BuildID.*//'
export CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABI_RUNNER="qemu-arm -L $SYSROOT"
cargo +nightly test -Z build-std --release --target "$TARGET" -p phil-wire -p phil-rio --no-run

COPROC_BIN="$REPO/target/release/phil-coproc"
[ -x "$COPROC_BIN" ] || { echo "error: $COPROC_BIN missing: cargo build --release --workspace --bins" >&2; exit 1; }

in_loopback_namespace() {
  if unshare --net -- true 2>/dev/null; then
    unshare --net -- bash -c 'ip link set lo up && exec "$@"' in_loopback_namespace "$@"
  elif [ "${PHIL_ALLOW_NETWORK:-0}" = 1 ]; then
    echo "!! no network namespace; PHIL_ALLOW_NETWORK=1: on this machine's loopback"
    "$@"
  else
    echo "error: cannot create a network namespace (unshare --net); PHIL_ALLOW_NETWORK=1 runs it anyway" >&2
    exit 1
  fi
}

phase "phil-wire and phil-rio tests under qemu-arm"
in_loopback_namespace env CARGO_NET_OFFLINE=true cargo +nightly test -Z build-std --release \
  --target "$TARGET" -p phil-wire -p phil-rio -- --test-threads=2 2>&1 |
  tee "$CARGO_TARGET_DIR/tests.log" | grep -E '^(test result|error|failures)' || true
if grep -qE '^test result: FAILED|^error' "$CARGO_TARGET_DIR/tests.log" ||
  ! grep -q '^test result: ok' "$CARGO_TARGET_DIR/tests.log"; then
  echo "error: the ARM tests failed; see $CARGO_TARGET_DIR/tests.log" >&2
  exit 1
fi

phase "ARM phil-latency → ARM phil-netem → x86 gateway, on loopback"
run_link_check() {
  set -euo pipefail
  # Global, not local: the EXIT trap runs after this function has returned.
  check_dir="$(mktemp -d)"
  trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$check_dir"' EXIT
  local dir="$check_dir" port=47811
  printf 'instance = "roborio-check"\n[gateway]\nbind = "127.0.0.1:%s"\n[nt]\nenabled = false\n' \
    "$port" >"$dir/phil.toml"
  "$COPROC_BIN" run --config "$dir/phil.toml" 2>"$dir/coproc.log" &
  qemu-arm -L "$SYSROOT" "$OUT/phil-netem" --listen 127.0.0.1:47812 --upstream "127.0.0.1:$port" \
    --delay-ms 1 >"$dir/netem.log" 2>&1 &
  sleep 2
  qemu-arm -L "$SYSROOT" "$OUT/phil-latency" 127.0.0.1:47812 --bind 127.0.0.1:0 --count 300 \
    --rate 100 --quiet --json --expect-offset-us 0 >"$dir/latency.out"
  grep -v '^{' "$dir/latency.out" | sed -n '1,8p'
  tail -1 "$dir/latency.out" | python3 -c '
import json, sys
d = json.load(sys.stdin)
ok = d["sent"] == 300 and d["lost"] == 0 and abs(d["offset_error_us"]) <= 500
print("roborio: ARM phil-latency through ARM phil-netem (1 ms each way): %d of %d answered, "
      "p50 rtt %.0f µs, offset error %+.1f µs ± %.1f µs: %s"
      % (d["sent"] - d["lost"], d["sent"], d["rtt_us"]["p50"], d["offset_error_us"],
         d["offset_uncertainty_us"], "ok" if ok else "FAILED"))
sys.exit(0 if ok else 1)
'
}
export -f run_link_check
export COPROC_BIN OUT SYSROOT
in_loopback_namespace bash -c run_link_check
phase "done"
