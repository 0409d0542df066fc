#!/usr/bin/env bash
# The whole test suite. Installs what the tests need, then: fmt, clippy, build, test.
set -euo pipefail
cd "$(dirname "$0")"

echo "== toolchain components"
rustup component add rustfmt clippy >/dev/null 2>&1 || true

echo "== Debian packages the build and tests need"
# libclang-dev: bindgen for the v4l2 bindings (camera capture). shellcheck: the deploy scripts.
# g++: the C++ binding test.
need=()
for pkg in libclang-dev shellcheck g++; do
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

echo "== cargo test"
cargo test --workspace --release -- --test-threads=2
