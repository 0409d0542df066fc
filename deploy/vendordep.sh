#!/usr/bin/env bash
# Builds phil's vendordep as a Maven repository: the Java classes (phil-java), libphilrio for
# every platform this machine can build (phil-driver for Java's JNI, phil-cpp for C++), the C/C++
# headers, and the vendordep files phil.json (2027: SystemCore) and phil-2026.json (roboRIO), each
# listing exactly the platforms the repository holds.
#
#   deploy/vendordep.sh [--out DIR] [--dry-run]
#       DIR: default target/vendordep/maven. A robot project uses it with mavenUrls
#       ["file:///abs/path/to/DIR"] in its copy of DIR/phil.json (or DIR/phil-2026.json).
#
# Platforms (WPILib's names), each built when its Rust target and linker are installed, else
# skipped with what to install:
#   linuxx86-64      this machine (x86-64 Linux), desktop simulation
#   linuxarm64       aarch64-unknown-linux-gnu (aarch64-linux-gnu-gcc): arm64 Linux, e.g. a Pi
#   linuxsystemcore  the same aarch64 build: SystemCore (2027)
#   linuxathena      arm-unknown-linux-gnueabi (the roboRIO toolchain): roboRIO (2026)
#   windowsx86-64, osxuniversal: need a Windows / macOS build machine; never built here.
# --dry-run prints every step and builds nothing. PHIL_AARCH64_LINKER and PHIL_RIO_LINKER name
# the cross linkers; CARGO_TARGET_DIR is honoured.
set -euo pipefail
SCRIPT=vendordep.sh
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

TARGET_DIR="${CARGO_TARGET_DIR:-$REPO_ROOT/target}"
OUT=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) OUT="${2:-}"; shift 2 || die "--out needs a directory" ;;
    --dry-run) DRY_RUN=1; shift ;;
    -h | --help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
OUT="${OUT:-$TARGET_DIR/vendordep/maven}"
STAGE="$TARGET_DIR/vendordep/stage"
VERSION="$(sed -n 's/^version = "\(.*\)"/\1/p' "$REPO_ROOT/Cargo.toml" | head -n 1)"
[ -n "$VERSION" ] || die "no workspace version in $REPO_ROOT/Cargo.toml"
GROUP_DIR="$OUT/org/philfrc"

[ "$DRY_RUN" -eq 1 ] && note "vendordep.sh: dry run: every step is printed, nothing is built or written"
note "== prerequisites"
check_cmd cargo "install Rust with rustup (https://rustup.rs)"
check_cmd javac "install a JDK 17+ (apt-get install openjdk-17-jdk-headless)"
check_cmd jar "install a JDK 17+ (apt-get install openjdk-17-jdk-headless)"
check_cmd python3 "apt-get install python3 (writes the vendordep JSON)"
check_missing

# target_ready TRIPLE: the Rust standard library for TRIPLE is installed.
target_ready() {
  command -v rustup >/dev/null 2>&1 && rustup target list --installed 2>/dev/null | grep -qx "$1"
}

# Each build: "TRIPLE|LINKER-ENV|LINKER|PLATFORM:DIR ...". The host build has no triple.
BUILDS=()
SKIPPED=()
if [ "$(uname -s)-$(uname -m)" = "Linux-x86_64" ]; then
  BUILDS+=("|||linuxx86-64:linux/x86-64")
  have "linuxx86-64 (this machine)"
else
  SKIPPED+=("linuxx86-64: build this on an x86-64 Linux machine")
fi
AARCH64_LINKER="${PHIL_AARCH64_LINKER:-aarch64-linux-gnu-gcc}"
if ! target_ready aarch64-unknown-linux-gnu; then
  SKIPPED+=("linuxarm64, linuxsystemcore: rustup target add aarch64-unknown-linux-gnu")
elif ! command -v "$AARCH64_LINKER" >/dev/null 2>&1; then
  SKIPPED+=("linuxarm64, linuxsystemcore: apt-get install gcc-aarch64-linux-gnu (or set PHIL_AARCH64_LINKER)")
else
  BUILDS+=("aarch64-unknown-linux-gnu|CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER|$AARCH64_LINKER|linuxarm64:linux/arm64 linuxsystemcore:linux/systemcore")
  have "linuxarm64, linuxsystemcore (aarch64-unknown-linux-gnu, $AARCH64_LINKER)"
fi
RIO_LINKER="${PHIL_RIO_LINKER:-}"
if ! target_ready arm-unknown-linux-gnueabi; then
  SKIPPED+=("linuxathena: rustup target add arm-unknown-linux-gnueabi, and the roboRIO toolchain")
elif ! find_linker RIO_LINKER arm-frc2026-linux-gnueabi-gcc arm-frc2025-linux-gnueabi-gcc arm-linux-gnueabi-gcc ||
  ! command -v "$RIO_LINKER" >/dev/null 2>&1; then
  SKIPPED+=("linuxathena: the roboRIO toolchain (./gradlew installRoboRioToolchain, or PHIL_RIO_LINKER)")
else
  BUILDS+=("arm-unknown-linux-gnueabi|CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABI_LINKER|$RIO_LINKER|linuxathena:linux/athena")
  have "linuxathena (arm-unknown-linux-gnueabi, $RIO_LINKER)"
fi
SKIPPED+=("windowsx86-64: needs a Windows build machine" "osxuniversal: needs a macOS build machine")
for s in "${SKIPPED[@]}"; do
  note "  skip    $s"
done

note "== build libphilrio"
# A fresh stage: nothing left from an earlier run may end up in a zip.
run rm -rf "$STAGE"
PLATFORMS=()
for b in "${BUILDS[@]}"; do
  IFS='|' read -r triple linker_env linker dirs <<<"$b"
  if [ -z "$triple" ]; then
    run cargo build --manifest-path "$REPO_ROOT/Cargo.toml" --release -p phil-rio-ffi
    built="$TARGET_DIR/release"
  else
    run env "$linker_env=$linker" \
      cargo build --manifest-path "$REPO_ROOT/Cargo.toml" --release --target "$triple" -p phil-rio-ffi
    built="$TARGET_DIR/$triple/release"
  fi
  for pd in $dirs; do
    platform="${pd%%:*}" dir="${pd#*:}"
    PLATFORMS+=("$platform")
    run mkdir -p "$STAGE/$platform/$dir/shared" "$STAGE/${platform}static/$dir/static"
    run cp "$built/libphilrio.so" "$STAGE/$platform/$dir/shared/libphilrio.so"
    run cp "$built/libphilrio.a" "$STAGE/${platform}static/$dir/static/libphilrio.a"
  done
done

note "== Java classes"
JAVA_SRC="$REPO_ROOT/rio-client/java/src/main/java"
run mkdir -p "$STAGE/classes" "$STAGE/headers"
run javac --release 17 -Xlint:all -Werror -d "$STAGE/classes" \
  "$JAVA_SRC/org/philfrc/phil/Phil.java" "$JAVA_SRC/org/philfrc/phil/PhilException.java"
run cp "$REPO_ROOT/rio-client/ffi/include/phil_rio.h" "$REPO_ROOT/rio-client/ffi/include/phil_rio.hpp" "$STAGE/headers/"

# pom ARTIFACT PACKAGING: the artifact's .pom (Gradle resolves a fixed version without metadata).
pom() {
  local dir="$GROUP_DIR/$1/$VERSION"
  note "+ write $dir/$1-$VERSION.pom"
  if [ "$DRY_RUN" -eq 0 ]; then
    cat >"$dir/$1-$VERSION.pom" <<EOF
<?xml version="1.0" encoding="UTF-8"?>
<project xmlns="http://maven.apache.org/POM/4.0.0" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
    xsi:schemaLocation="http://maven.apache.org/POM/4.0.0 https://maven.apache.org/xsd/maven-4.0.0.xsd">
  <modelVersion>4.0.0</modelVersion>
  <groupId>org.philfrc</groupId>
  <artifactId>$1</artifactId>
  <version>$VERSION</version>
  <packaging>$2</packaging>
</project>
EOF
  fi
}

# zipdir ZIP DIR: a plain zip (no manifest) of DIR's contents.
zipdir() { run jar --create --no-manifest --file "$1" -C "$2" .; }

note "== Maven repository $OUT"
run rm -rf "$GROUP_DIR"
for a in phil-java phil-driver phil-cpp; do
  run mkdir -p "$GROUP_DIR/$a/$VERSION"
done
J="$GROUP_DIR/phil-java/$VERSION/phil-java-$VERSION"
run jar --create --file "$J.jar" -C "$STAGE/classes" .
run jar --create --no-manifest --file "$J-sources.jar" -C "$JAVA_SRC" .
pom phil-java jar
zipdir "$GROUP_DIR/phil-cpp/$VERSION/phil-cpp-$VERSION-headers.zip" "$STAGE/headers"
for p in "${PLATFORMS[@]}"; do
  zipdir "$GROUP_DIR/phil-driver/$VERSION/phil-driver-$VERSION-$p.zip" "$STAGE/$p"
  zipdir "$GROUP_DIR/phil-cpp/$VERSION/phil-cpp-$VERSION-$p.zip" "$STAGE/$p"
  zipdir "$GROUP_DIR/phil-cpp/$VERSION/phil-cpp-$VERSION-${p}static.zip" "$STAGE/${p}static"
done
pom phil-driver pom
pom phil-cpp pom

# The vendordep files, each with its platform lists cut to what was built.
for f in phil.json phil-2026.json; do
  note "+ write $OUT/$f (platforms: ${PLATFORMS[*]:-none})"
  if [ "$DRY_RUN" -eq 0 ]; then
    python3 - "$REPO_ROOT/rio-client/vendordep/$f" "$OUT/$f" "${PLATFORMS[@]}" <<'EOF'
import json, sys
src, dst, built = sys.argv[1], sys.argv[2], set(sys.argv[3:])
v = json.load(open(src))
for dep in v["jniDependencies"]:
    dep["validPlatforms"] = [p for p in dep["validPlatforms"] if p in built]
for dep in v["cppDependencies"]:
    dep["binaryPlatforms"] = [p for p in dep["binaryPlatforms"] if p in built]
with open(dst, "w") as out:
    json.dump(v, out, indent=4)
    out.write("\n")
EOF
  fi
done

note "== done"
note "Maven repository: $OUT (version $VERSION), platforms: ${PLATFORMS[*]:-none}."
note "Robot project: copy $OUT/phil.json (2027, SystemCore) or $OUT/phil-2026.json (roboRIO)"
note "into vendordeps/ and set its mavenUrls to [\"file://$OUT\"]."
[ "$DRY_RUN" -eq 1 ] && note "(dry run: nothing was built or written)"
exit 0
