#!/usr/bin/env bash
# Builds phil's robot-controller library (libphilrio.so: the C ABI, the JNI exports of the Java
# class and what the Python binding loads) for the robot controller and copies it there.
#
#   deploy/rio.sh --team 1234 [--controller roborio|systemcore] [--host HOST] [--user USER]
#                 [--dest DIR] [--dry-run]
#
#   --controller roborio (default): the roboRIO, arm-unknown-linux-gnueabi; copies to
#       lvuser@roborio-TEAM-frc.local (or 10.TE.AM.2):/home/lvuser/phil.
#   --controller systemcore: the 2027 SystemCore (Raspberry Pi CM5), aarch64-unknown-linux-gnu
#       with aarch64-linux-gnu-gcc; copies to systemcore@robot.local (or 10.TE.AM.2, USB
#       172.29.0.1 / 172.28.0.1, Wi-Fi 172.30.0.1):/home/systemcore/phil. --team is optional.
#
# Java and C++ robot projects normally get the library through the vendordep instead
# (rio-client/vendordep/), which GradleRIO deploys with the robot program; this script is for
# RobotPy robots, for trying a build before it is published, and for C programs.
#
# Steps: check prerequisites (the Rust target, a linker for it, ssh/scp, the controller answering
# ssh), cargo build, then copy lib/libphilrio.so and python/phil_rio.py to DEST. --dry-run prints
# every step and contacts nothing. PHIL_RIO_LINKER overrides the linker.
set -euo pipefail
SCRIPT=rio.sh
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

CONTROLLER=roborio
TEAM=""
HOST=""
USER_NAME=""
DEST=""

while [ $# -gt 0 ]; do
  case "$1" in
    --team) TEAM="${2:-}"; shift 2 || die "--team needs a number" ;;
    --controller) CONTROLLER="${2:-}"; shift 2 || die "--controller needs roborio or systemcore" ;;
    --host) HOST="${2:-}"; shift 2 || die "--host needs a name or address" ;;
    --user) USER_NAME="${2:-}"; shift 2 || die "--user needs a name" ;;
    --dest) DEST="${2:-}"; shift 2 || die "--dest needs a directory" ;;
    --dry-run) DRY_RUN=1; shift ;;
    -h | --help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done

case "$CONTROLLER" in
  roborio)
    NAME=roboRIO
    TARGET=arm-unknown-linux-gnueabi
    LINKER_ENV=CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABI_LINKER
    LINKERS=(arm-frc2026-linux-gnueabi-gcc arm-frc2025-linux-gnueabi-gcc arm-linux-gnueabi-gcc)
    LINKER_HINT="install the roboRIO toolchain: run './gradlew installRoboRioToolchain' in any WPILib robot project and add ~/.gradle/toolchains/frc/2026/roborio/bin to PATH (or apt-get install gcc-arm-linux-gnueabi), or set PHIL_RIO_LINKER"
    USER_NAME="${USER_NAME:-lvuser}"
    DEST="${DEST:-/home/lvuser/phil}"
    if [ -z "$TEAM" ] && [ -z "$HOST" ]; then
      die "say which robot: --team NUMBER (or --host HOST); see --help"
    fi
    ;;
  systemcore)
    NAME=SystemCore
    TARGET=aarch64-unknown-linux-gnu
    LINKER_ENV=CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER
    LINKERS=(aarch64-linux-gnu-gcc)
    LINKER_HINT="apt-get install gcc-aarch64-linux-gnu, or set PHIL_RIO_LINKER"
    # The user and home GradleRIO deploys robot programs with (its SystemCore target).
    USER_NAME="${USER_NAME:-systemcore}"
    DEST="${DEST:-/home/systemcore/phil}"
    ;;
  *) die "unknown controller '$CONTROLLER': roborio or systemcore" ;;
esac
if [ -n "$TEAM" ] && ! valid_team "$TEAM"; then
  die "team number '$TEAM' is not valid: FRC team numbers are 1..=25599"
fi
if [ -n "$HOST" ]; then
  HOSTS=("$HOST")
elif [ "$CONTROLLER" = systemcore ]; then
  systemcore_hosts "$TEAM"
else
  HOSTS=("roborio-${TEAM}-frc.local" "$(team_ip "$TEAM" 2)")
fi

TARGET_DIR="${CARGO_TARGET_DIR:-$REPO_ROOT/target}"
ARTIFACT="$TARGET_DIR/$TARGET/release/libphilrio.so"
LINKER="${PHIL_RIO_LINKER:-}"

[ "$DRY_RUN" -eq 1 ] && note "rio.sh: dry run: every step is printed, nothing is built, copied or contacted"
note "controller: $NAME ($CONTROLLER), target $TARGET, ${USER_NAME}@{${HOSTS[*]}}:$DEST"
note "== prerequisites"
check_cmd cargo "install Rust with rustup (https://rustup.rs)"
check_target "$TARGET"
if find_linker LINKER "${LINKERS[@]}"; then
  if command -v "$LINKER" >/dev/null 2>&1; then
    have "linker $LINKER"
  else
    need "linker $LINKER (PHIL_RIO_LINKER)" "PHIL_RIO_LINKER=$LINKER is not on PATH"
  fi
else
  LINKER="${LINKERS[0]}"
  need "linker for $TARGET" "$LINKER_HINT"
fi
check_cmd ssh "apt-get install openssh-client"
check_cmd scp "apt-get install openssh-client"
check_missing
# The robot is only contacted once everything local is in place.
if ! pick_host "$USER_NAME" "${HOSTS[@]}"; then
  tried="${HOSTS[*]/#/$USER_NAME@}"
  die "cannot reach ${tried// / or } over ssh: is the $NAME on, is this computer on its network (radio Wi-Fi, USB or Ethernet), and does 'ssh ${USER_NAME}@${HOSTS[0]}' log in without a password (ssh-copy-id)? (--host picks another address)"
fi

note "== build libphilrio for the $NAME ($TARGET)"
run env "$LINKER_ENV=$LINKER" \
  cargo build --manifest-path "$REPO_ROOT/Cargo.toml" --release --target "$TARGET" -p phil-rio-ffi
if [ "$DRY_RUN" -eq 0 ] && [ ! -f "$ARTIFACT" ]; then
  die "the build did not produce $ARTIFACT"
fi

note "== copy to ${USER_NAME}@${HOST}:${DEST}"
run_ssh "${USER_NAME}@${HOST}" mkdir -p "$DEST/lib" "$DEST/python"
run scp "${SSH_OPTS[@]}" "$ARTIFACT" "${USER_NAME}@${HOST}:$DEST/lib/libphilrio.so"
run scp "${SSH_OPTS[@]}" "$REPO_ROOT/rio-client/python/phil_rio.py" "${USER_NAME}@${HOST}:$DEST/python/phil_rio.py"

note "== done"
note "libphilrio.so is in $DEST/lib on the $NAME. RobotPy: phil_rio.py finds it there (copy"
note "$DEST/python/phil_rio.py next to robot.py, or add it to your project). C/C++: link with"
note "-L$DEST/lib -lphilrio and -Wl,-rpath,$DEST/lib."
[ "$DRY_RUN" -eq 1 ] && note "(dry run: nothing was built, copied or contacted)"
exit 0
