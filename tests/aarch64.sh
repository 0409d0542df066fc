#!/usr/bin/env bash
# phil on 64-bit ARM (the co-processor's aarch64), built and tested on an x86-64 Debian machine:
#
#   1. installs the cross toolchain and qemu-user if missing (gcc/g++-aarch64-linux-gnu,
#      libc6-dev-arm64-cross, qemu-user, binfmt-support; apt-get, as root) and the Rust target;
#   2. registers qemu-aarch64 in binfmt_misc (mounting it if needed) with the 'F' flag, so any
#      aarch64 program runs, also one started by another (the service's processes, the binding
#      test's C programs) and inside namespaces. Where that is impossible it says so and runs
#      only what cargo's runner (`qemu-aarch64 -L /usr/aarch64-linux-gnu`) can: the phil-wire
#      and phil-rio tests;
#   3. cross-builds the workspace in release (`--workspace --bins`, plus phil-rio-ffi);
#   4. runs under qemu the tests of phil-wire (including the golden wire bytes), phil-rio, the
#      bindings test's C and C++ programs (cross-compiled, `PHIL_CC`/`PHIL_CXX`) and the pipeline
#      test (the real multi-process service over iceoryx2, the aarch64 binaries), then
#      `phil-demo --no-vision --duration 10 --json` and the camera demo, and prints how many
#      tests passed per crate and the demos' figures. Not run, and listed by name as NOT RUN:
#      the Java and Python binding tests (they need an aarch64 JVM / CPython, which this
#      machine does not have) and two pipeline tests that assert native speed.
#
# Usage: tests/aarch64.sh (test.sh calls it). The cross build goes to its own target dir,
# $PHIL_AARCH64_TARGET_DIR (default target/aarch64), so it never waits on the main one's lock.
# PHIL_AARCH64_CAMERA_TESTS=1 adds the co-processor's camera detection and pose tests (slow
# under emulation, so not by default).
# Tests run in a network namespace with loopback only, like test.sh's; PHIL_ALLOW_NETWORK=1
# runs them on this machine's network where no namespace can be made.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$PWD"
TARGET=aarch64-unknown-linux-gnu
SYSROOT=/usr/aarch64-linux-gnu
export CARGO_TARGET_DIR="${PHIL_AARCH64_TARGET_DIR:-$REPO/target/aarch64}"
OUT="$CARGO_TARGET_DIR/$TARGET/release"
START=$SECONDS

phase() { echo "== aarch64: $* ($((SECONDS - START)) s)"; }

phase "Debian packages (cross toolchain, qemu-user)"
need=()
# iproute2: `ip`, to bring up loopback in the tests' network namespace.
for pkg in gcc-aarch64-linux-gnu g++-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user binfmt-support iproute2; do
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
if ! rustup target list --installed | grep -qx "$TARGET"; then
  rustup target add "$TARGET"
fi

# The C compilers for build scripts (apriltag-sys compiles C with `cc`), the linker, and the
# prefix qemu finds the aarch64 loader and libraries under (inherited by every child process).
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export CXX_aarch64_unknown_linux_gnu=aarch64-linux-gnu-g++
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export QEMU_LD_PREFIX="$SYSROOT"

phase "binfmt_misc"
BINFMT=/proc/sys/fs/binfmt_misc
# ELF64, little-endian, EM_AARCH64 (0xb7), executables and shared objects: qemu-user's own values.
MAGIC='\x7f\x45\x4c\x46\x02\x01\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x02\x00\xb7\x00'
MASK='\xff\xff\xff\xff\xff\xff\xff\x00\xff\xff\xff\xff\xff\xff\xff\xff\xfe\xff\xff\xff'
binfmt_note=""
register_binfmt() {
  if [ ! -e "$BINFMT/register" ]; then
    mount -t binfmt_misc binfmt_misc "$BINFMT" 2>/dev/null || {
      binfmt_note="cannot mount binfmt_misc at $BINFMT (not root, or no such kernel support)"
      return 1
    }
  fi
  if [ -e "$BINFMT/qemu-aarch64" ]; then
    if ! grep -qx enabled "$BINFMT/qemu-aarch64"; then
      echo 1 >"$BINFMT/qemu-aarch64" 2>/dev/null || {
        binfmt_note="qemu-aarch64 is registered but disabled, and cannot be enabled"
        return 1
      }
    fi
    echo "qemu-aarch64 already registered: $(grep -E '^(interpreter|flags)' "$BINFMT/qemu-aarch64" | tr '\n' ' ')"
    return 0
  fi
  local qemu
  qemu="$(command -v qemu-aarch64-static || command -v qemu-aarch64 || true)"
  if [ -z "$qemu" ]; then
    binfmt_note="no qemu-aarch64 on PATH"
    return 1
  fi
  # F: the kernel opens the interpreter now, so it is found in any mount namespace later.
  printf ':qemu-aarch64:M::%s:%s:%s:F\n' "$MAGIC" "$MASK" "$qemu" >"$BINFMT/register" 2>/dev/null || {
    binfmt_note="cannot write $BINFMT/register (needs root)"
    return 1
  }
  echo "registered qemu-aarch64 → $qemu (flags F)"
}
# Proof that it works: a cross-compiled C program, run directly.
probe_dir="$(mktemp -d)"
trap 'rm -rf "$probe_dir"' EXIT
printf 'int main(void) { return 42; }\n' >"$probe_dir/probe.c"
aarch64-linux-gnu-gcc "$probe_dir/probe.c" -o "$probe_dir/probe"
HAVE_BINFMT=0
if register_binfmt; then
  rc=0
  "$probe_dir/probe" 2>/dev/null || rc=$?
  if [ "$rc" -eq 42 ]; then
    HAVE_BINFMT=1
  else
    binfmt_note="registered, but an aarch64 program does not run (exit $rc)"
  fi
fi
if [ "$HAVE_BINFMT" -eq 1 ]; then
  echo "aarch64 programs run directly (binfmt_misc → qemu-aarch64, QEMU_LD_PREFIX=$SYSROOT)"
else
  echo "!! binfmt_misc: $binfmt_note."
  echo "!! Running only what cargo's runner (qemu-aarch64 -L $SYSROOT) can: the phil-wire and"
  echo "!! phil-rio tests. NOT RUN: the bindings and pipeline tests and phil-demo (they start"
  echo "!! aarch64 programs from aarch64 programs, which needs binfmt_misc)."
  export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $SYSROOT"
fi

phase "cross build (release, $TARGET, into $CARGO_TARGET_DIR)"
cargo build --release --target "$TARGET" --workspace --bins
cargo build --release --target "$TARGET" -p phil-rio-ffi
cargo test --release --target "$TARGET" -p phil-wire --no-run
cargo test --release --target "$TARGET" -p phil-rio --no-run
if [ "$HAVE_BINFMT" -eq 1 ]; then
  cargo test --release --target "$TARGET" -p phil-tests --test bindings --test pipeline --no-run
fi
CAMERA_TESTS="${PHIL_AARCH64_CAMERA_TESTS:-0}"
if [ "$CAMERA_TESTS" = 1 ]; then
  cargo test --release --target "$TARGET" -p phil-coproc --test camera_pose --test camera_detect --no-run
fi

# The tests get loopback only, as in test.sh.
isolated() {
  unshare --net -- bash -c 'ip link set lo up && ip addr add 198.51.100.1/32 dev lo && exec "$@"' isolated "$@"
}
if ! isolated true 2>/dev/null; then
  if [ "${PHIL_ALLOW_NETWORK:-0}" = 1 ]; then
    echo "!! cannot create a network namespace; PHIL_ALLOW_NETWORK=1: using this machine's network"
    isolated() { "$@"; }
  else
    echo "error: cannot create a network namespace (unshare --net needs root or user namespaces)." >&2
    echo "       The tests run with loopback only; set PHIL_ALLOW_NETWORK=1 to run them anyway." >&2
    exit 1
  fi
fi

LOGS="$CARGO_TARGET_DIR/aarch64-logs"
mkdir -p "$LOGS"
summary=()
failed=0
# run_tests NAME CARGO-TEST-ARGS... -- HARNESS-ARGS...: runs them under qemu, records the counts.
run_tests() {
  local name="$1" log="$LOGS/$1.log" rc=0
  shift
  phase "tests under qemu: $name"
  isolated env CARGO_NET_OFFLINE=true cargo test --release --target "$TARGET" "$@" 2>&1 |
    tee "$log" || rc=$?
  local counts
  counts="$(awk '/^test result:/ { p += $4; f += $6; i += $8; x += $12 }
    END { printf "%d passed, %d failed, %d ignored, %d filtered out", p, f, i, x }' "$log")"
  if [ "$rc" -ne 0 ]; then
    failed=1
    counts="$counts — FAILED (exit $rc, log $log)"
  fi
  summary+=("$(printf '%-22s %s' "$name" "$counts")")
}

run_tests phil-wire -p phil-wire -- --test-threads=2
run_tests phil-rio -p phil-rio -- --test-threads=2
if [ "$CAMERA_TESTS" = 1 ]; then
  # Opt-in (about 8 minutes emulated): detection and pose accuracy on rendered frames, with the
  # AprilTag C library as cross-compiled. The recall comparison with WPILib's detector is left out.
  run_tests "phil-coproc camera" -p phil-coproc --test camera_pose --test camera_detect -- \
    --test-threads=2 --skip recall_and_corner_error
fi
if [ "$HAVE_BINFMT" -eq 1 ]; then
  # Java and Python need an aarch64 JVM / CPython to load the aarch64 libphilrio: not here.
  not_run="$(cargo test --release --target "$TARGET" -p phil-tests --test bindings -- --list 2>/dev/null |
    sed -n 's/: test$//p' | grep -E 'java|python' | tr '\n' ' ' || true)"
  PHIL_CC=aarch64-linux-gnu-gcc PHIL_CXX=aarch64-linux-gnu-g++ \
    run_tests "bindings (C, C++)" -p phil-tests --test bindings -- --test-threads=1 --skip java --skip python
  summary+=("$(printf '%-22s %s' "" "NOT RUN (no aarch64 JVM / CPython here): ${not_run:-none}")")
  # Two pipeline tests assert native speed, which emulation does not have:
  # demo_runs_and_reports_json wants the synthetic camera at > 10 fps (emulated, rendering and
  # AprilTag detection run at about 1 fps: the camera demo below runs the same chain, on the
  # aarch64 build of the AprilTag C library, with checks that hold here), and
  # killed_publish_costs_the_robot_a_restart_not_a_second a restart within 600 ms (emulated,
  # starting a process takes most of a second).
  run_tests pipeline -p phil-tests --test pipeline -- --test-threads=1 \
    --skip demo_runs_and_reports_json --skip killed_publish_costs_the_robot_a_restart_not_a_second
  summary+=("$(printf '%-22s %s' "" "NOT RUN (assert native speed): demo_runs_and_reports_json (camera > 10 fps; see the camera demo), killed_publish_costs_the_robot_a_restart_not_a_second (restart < 600 ms)")")

  # demo NAME CHECK ARGS...: runs phil-demo under qemu, prints its report and last JSON line,
  # and checks that line with the Python expression CHECK (over `d`, the parsed JSON).
  demo() {
    local name="$1" check="$2" log="$LOGS/$1.log" rc=0 json verdict
    shift 2
    phase "$name: phil-demo $* under qemu"
    isolated "$OUT/phil-demo" "$@" >"$log" 2>&1 || rc=$?
    json="$(grep '^{' "$log" | tail -n 1 || true)"
    if [ "$rc" -ne 0 ] || [ -z "$json" ]; then
      tail -n 20 "$log"
      verdict="FAILED (exit $rc, no JSON line; log $log)"
    else
      sed '$d' "$log" | tr '\r' '\n' | grep -v '^  t ' | tail -n 22
      echo "$json"
      verdict="$(printf '%s' "$json" | python3 -c "
import json, sys
d = json.load(sys.stdin)
ok = $check
print(('ok: ' if ok else 'FAILED: ') + 'poses back %d of %d drive samples, e2e p50 %.0f us, rmse %.3f m (dead reckoning %.3f m), camera %d frames, %d fixes, fusion accepted %d, rejected %d' % (
    d['poses_received'], d['drive_samples_sent'], d['e2e_latency_us']['p50'] or 0,
    d['position_rmse_m'], d['baseline']['position_rmse_m'], d['camera_frames'],
    d['camera_fixes_published'], d['fusion_vision_accepted'], d['fusion_vision_rejected']))
" || echo "FAILED: cannot read the JSON line")"
    fi
    case "$verdict" in ok:*) ;; *) failed=1 ;; esac
    summary+=("$(printf '%-22s %s' "$name" "$verdict")")
  }
  poses_back="d['poses_received'] >= 0.95 * d['drive_samples_sent'] > 0"
  demo phil-demo "$poses_back and d['vision_source'] == 'off'" --no-vision --duration 10 --json
  # The camera chain on aarch64: the camera process renders, detects (the AprilTag C library as
  # cross-compiled) and solves fixes, and fusion's gate rejects almost none of them (a
  # cross-compilation fault would make them all wrong; since the detector reads the far hub's
  # ~7 px tags, one fix in ~60 can fail the gate natively too, so ≤ 5 % are allowed). How many fusion
  # applies depends on the emulated speed: fixes over 1.5 s late ([fusion] history_s) are too
  # old, and on a busy machine most are, so that figure is reported, not asserted.
  demo "phil-demo (camera)" "$poses_back and d['vision_source'] == 'camera' and \
d['camera_fixes_published'] > 0 and d['fusion_vision_rejected'] <= 0.05 * d['camera_fixes_published']" --duration 15 --json
else
  summary+=("$(printf '%-22s %s' "bindings, pipeline" "NOT RUN: $binfmt_note")")
  summary+=("$(printf '%-22s %s' "phil-demo" "NOT RUN: $binfmt_note")")
fi

echo
echo "== aarch64 ($TARGET) under qemu-user, $((SECONDS - START)) s in all:"
printf '   %s\n' "${summary[@]}"
if [ "$failed" -ne 0 ]; then
  echo "error: aarch64 tests failed (logs in $LOGS)" >&2
  exit 1
fi
