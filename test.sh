#!/usr/bin/env bash
# The whole test suite. Installs what the tests need, then: fmt, clippy, build, test, fuzz.
set -euo pipefail
cd "$(dirname "$0")"

echo "== toolchain components"
rustup component add rustfmt clippy >/dev/null 2>&1 || true

echo "== Debian packages the build and tests need"
# shellcheck: the deploy scripts. g++: the C++ binding test. strace: the loopback-only test of
# the demo. iproute2: `ip`, to bring up loopback in the tests' network namespace.
# (Building phil itself needs nothing beyond Rust and `cc`.)
need=()
for pkg in shellcheck g++ strace iproute2; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
# A JDK (javac 17+) for the Java binding's tests, unless one is on PATH already.
command -v javac >/dev/null 2>&1 || need+=(openjdk-17-jdk-headless)
if [ "${#need[@]}" -gt 0 ]; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi

echo "== python peers (WPILib's own estimators and detectors, pinned, in .venv)"
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/pip install --quiet --disable-pip-version-check -r peers/requirements.txt
# The peer comparisons must run in the test command, not be skipped quietly.
export PHIL_REQUIRE_WPILIB=1

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy"
cargo clippy --workspace --all-targets --release -- -D warnings

echo "== cargo build --release (binaries the end-to-end tests start)"
cargo build --workspace --release --bins
# libphilrio.so / .a, which the bindings tests (C, C++, Java, Python) load and link.
cargo build --release -p phil-rio-ffi

echo "== cargo test (in a network namespace with loopback only)"
# Every dependency is fetched and built above; inside, nothing can reach another machine even
# by mistake (a test that dials 10.TE.AM.x fails fast instead of leaving loopback).
cargo fetch --quiet
# Loopback also gets a TEST-NET-2 address (198.51.100.1/32, RFC 5737; on `lo`, no route to
# anywhere): resolvers asked with AI_ADDRCONFIG (libuv, so ntcore's NT4 client) find no IPv4 at
# all on a machine whose only address is 127.0.0.1, and would not even dial loopback.
isolated() {
  unshare --net -- bash -c 'ip link set lo up && ip addr add 198.51.100.1/32 dev lo && exec "$@"' isolated "$@"
}
if ! isolated true; then
  if [ "${PHIL_ALLOW_NETWORK:-0}" = 1 ]; then
    echo "!! cannot create a network namespace (unshare --net needs root or user namespaces);"
    echo "!! PHIL_ALLOW_NETWORK=1: running the tests on this machine's network instead"
    isolated() { "$@"; }
  else
    echo "error: cannot create a network namespace (unshare --net needs root or user namespaces)." >&2
    echo "       The tests run with loopback only; set PHIL_ALLOW_NETWORK=1 to run them anyway." >&2
    exit 1
  fi
fi
isolated env CARGO_NET_OFFLINE=true cargo test --workspace --release -- --test-threads=2

echo "== fuzzing: every fuzz target for 20 s (fuzz/run.sh; a long run is fuzz/run.sh 480)"
# Installs cargo-fuzz if missing and builds the targets (nightly, AddressSanitizer) here, with
# the network; the fuzzing itself runs in the loopback-only namespace like the tests. Any crash
# fails the test command; the input is left in fuzz/artifacts/<target>/.
fuzz/run.sh --build
isolated env CARGO_NET_OFFLINE=true fuzz/run.sh 20

echo "== aarch64 (SystemCore, co-processor boards): cross-build, then the wire, rio-client, bindings and pipeline tests and the demo under qemu"
# Installs the cross toolchain and qemu itself; its tests run in a loopback-only namespace too.
tests/aarch64.sh

echo "== roboRIO (32-bit ARM): phil-latency and phil-netem cross-built, run under qemu-arm against the service"
# Installs the cross toolchain, qemu and nightly's rust-src itself; runs in a loopback-only namespace.
tests/roborio.sh
