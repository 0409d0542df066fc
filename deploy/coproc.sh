#!/usr/bin/env bash
# Builds phil's co-processor service (phil-coproc) and installs it as a systemd service:
# the binary in /usr/local/bin, the config in /etc/phil/phil.toml (an existing one is kept unless
# --replace-config), the unit deploy/systemd/phil-coproc.service, then enables and (re)starts it.
#
#   deploy/coproc.sh --team 1234 [--host HOST] [--user pi] [--replace-config] [--dry-run]
#       cross-builds for aarch64-unknown-linux-gnu here and installs over ssh
#       (default host 10.TE.AM.11, the address the robot library talks to)
#   deploy/coproc.sh --controller systemcore [--team 1234] [--host HOST] [--user systemcore] ...
#       the same onto the 2027 robot controller itself, a SystemCore (Raspberry Pi CM5), beside
#       the robot program: config coproc/config/systemcore.toml (gateway on 127.0.0.1:5808, every
#       process off core 0 at nice 5), user systemcore, host robot.local (or 10.TE.AM.2, USB
#       172.29.0.1 / 172.28.0.1, Wi-Fi 172.30.0.1). Robot code then starts phil with "127.0.0.1".
#   deploy/coproc.sh --local [--controller systemcore] [--team 1234] [--replace-config] [--dry-run]
#       run on the co-processor (or SystemCore) itself: builds natively and installs there
#
# --team also writes `team = N` into the installed /etc/phil/phil.toml (a kept config too), so
# the gateway accepts that team's datagrams only.
#
# Every prerequisite is checked first (Rust target, linker, ssh, the host answering, sudo and
# systemd there) and a missing one stops the script saying what to install. --dry-run prints
# every step and contacts nothing. PHIL_COPROC_LINKER overrides the cross linker.
set -euo pipefail
SCRIPT=coproc.sh
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

TARGET=aarch64-unknown-linux-gnu
CONTROLLER=coproc
TEAM=""
HOST=""
USER_NAME=""
LOCAL=0
REPLACE_CONFIG=0
STAGE=/tmp/phil-deploy
SERVICE=phil-coproc.service

while [ $# -gt 0 ]; do
  case "$1" in
    --team) TEAM="${2:-}"; shift 2 || die "--team needs a number" ;;
    --controller) CONTROLLER="${2:-}"; shift 2 || die "--controller needs coproc or systemcore" ;;
    --host) HOST="${2:-}"; shift 2 || die "--host needs a name or address" ;;
    --user) USER_NAME="${2:-}"; shift 2 || die "--user needs a name" ;;
    --local) LOCAL=1; shift ;;
    --replace-config) REPLACE_CONFIG=1; shift ;;
    --dry-run) DRY_RUN=1; shift ;;
    -h | --help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done

if [ -n "$TEAM" ] && ! valid_team "$TEAM"; then
  die "team number '$TEAM' is not valid: FRC team numbers are 1..=25599"
fi
case "$CONTROLLER" in
  coproc)
    NAME=co-processor
    CONFIG_SRC="$REPO_ROOT/coproc/config/phil.toml"
    USER_NAME="${USER_NAME:-pi}"
    if [ "$LOCAL" -eq 0 ] && [ -z "$TEAM" ] && [ -z "$HOST" ]; then
      die "say where to install: --team NUMBER or --host HOST (cross-build and copy), or --local (on the co-processor itself); see --help"
    fi
    HOSTS=("${HOST:-$(team_ip "${TEAM:-0}" 11)}")
    ;;
  systemcore)
    NAME=SystemCore
    CONFIG_SRC="$REPO_ROOT/coproc/config/systemcore.toml"
    # GradleRIO's SystemCore target logs in as this user.
    USER_NAME="${USER_NAME:-systemcore}"
    if [ -n "$HOST" ]; then
      HOSTS=("$HOST")
    else
      systemcore_hosts "$TEAM"
    fi
    ;;
  *) die "unknown controller '$CONTROLLER': coproc (a separate co-processor) or systemcore" ;;
esac

TARGET_DIR="${CARGO_TARGET_DIR:-$REPO_ROOT/target}"
UNIT_SRC="$REPO_ROOT/deploy/systemd/$SERVICE"

[ "$DRY_RUN" -eq 1 ] && note "coproc.sh: dry run: every step is printed, nothing is built, installed or contacted"
if [ "$LOCAL" -eq 1 ]; then
  note "controller: $NAME ($CONTROLLER), on this machine, config ${CONFIG_SRC#"$REPO_ROOT"/}${TEAM:+ with team = $TEAM}"
else
  note "controller: $NAME ($CONTROLLER), target $TARGET, ${USER_NAME}@{${HOSTS[*]}}, config ${CONFIG_SRC#"$REPO_ROOT"/}${TEAM:+ with team = $TEAM}"
fi
note "== prerequisites"
check_cmd cargo "install Rust with rustup (https://rustup.rs)"
if [ "$LOCAL" -eq 1 ]; then
  check_cmd systemctl "this needs systemd (Raspberry Pi OS, Armbian, Ubuntu and Debian have it)"
  if [ "$(id -u)" -eq 0 ]; then
    SUDO=()
    have "root"
  elif command -v sudo >/dev/null 2>&1; then
    SUDO=(sudo)
    have "sudo"
  else
    SUDO=(sudo)
    need "root or sudo" "run as root, or apt-get install sudo"
  fi
  ARTIFACT="$TARGET_DIR/release/phil-coproc"
else
  check_target "$TARGET"
  LINKER="${PHIL_COPROC_LINKER:-}"
  if find_linker LINKER aarch64-linux-gnu-gcc && command -v "$LINKER" >/dev/null 2>&1; then
    have "linker $LINKER"
  else
    LINKER="${LINKER:-aarch64-linux-gnu-gcc}"
    need "linker $LINKER" "apt-get install gcc-aarch64-linux-gnu (or set PHIL_COPROC_LINKER)"
  fi
  check_cmd ssh "apt-get install openssh-client"
  check_cmd scp "apt-get install openssh-client"
  ARTIFACT="$TARGET_DIR/$TARGET/release/phil-coproc"
fi
check_missing

if [ "$LOCAL" -eq 0 ]; then
  if ! pick_host "$USER_NAME" "${HOSTS[@]}"; then
    tried="${HOSTS[*]/#/$USER_NAME@}"
    die "cannot reach ${tried// / or } over ssh: is the $NAME on and on the robot network, and does 'ssh ${USER_NAME}@${HOSTS[0]}' log in without a password (ssh-copy-id)? (--host, --user pick others)"
  fi
  if [ "$DRY_RUN" -eq 0 ]; then
    if ssh "${SSH_OPTS[@]}" "${USER_NAME}@${HOST}" 'sudo -n true && command -v systemctl' >/dev/null 2>&1; then
      have "sudo and systemd on $HOST"
    else
      die "${USER_NAME}@${HOST} needs passwordless sudo and systemd (add '${USER_NAME} ALL=(ALL) NOPASSWD: ALL' with visudo, or install as another --user)"
    fi
  fi
fi

note "== build phil-coproc"
if [ "$LOCAL" -eq 1 ]; then
  run cargo build --manifest-path "$REPO_ROOT/Cargo.toml" --release -p phil-coproc --bin phil-coproc
else
  run env "CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=$LINKER" \
    cargo build --manifest-path "$REPO_ROOT/Cargo.toml" --release --target "$TARGET" -p phil-coproc --bin phil-coproc
fi
if [ "$DRY_RUN" -eq 0 ] && [ ! -x "$ARTIFACT" ]; then
  die "the build did not produce $ARTIFACT"
fi

# on_target CMD...: runs CMD as root where the service goes (here, or over ssh).
on_target() {
  if [ "$LOCAL" -eq 1 ]; then
    run "${SUDO[@]}" "$@"
  else
    run_ssh "${USER_NAME}@${HOST}" sudo "$@"
  fi
}

if [ "$LOCAL" -eq 1 ]; then
  SRC_BIN="$ARTIFACT" SRC_CONFIG="$CONFIG_SRC" SRC_UNIT="$UNIT_SRC"
  note "== install on this machine"
else
  note "== copy to ${USER_NAME}@${HOST}:$STAGE"
  run_ssh "${USER_NAME}@${HOST}" mkdir -p "$STAGE"
  run scp "${SSH_OPTS[@]}" "$ARTIFACT" "$CONFIG_SRC" "$UNIT_SRC" "${USER_NAME}@${HOST}:$STAGE/"
  SRC_BIN="$STAGE/phil-coproc" SRC_CONFIG="$STAGE/$(basename "$CONFIG_SRC")" SRC_UNIT="$STAGE/$SERVICE"
  note "== install on $HOST"
fi
on_target sh -c 'id -u phil >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin --groups video phil'
on_target install -m 0755 "$SRC_BIN" /usr/local/bin/phil-coproc
on_target install -d -m 0755 /etc/phil
if [ "$REPLACE_CONFIG" -eq 1 ]; then
  on_target install -m 0644 "$SRC_CONFIG" /etc/phil/phil.toml
else
  on_target sh -c "test -e /etc/phil/phil.toml || install -m 0644 '$SRC_CONFIG' /etc/phil/phil.toml"
fi
if [ -n "$TEAM" ]; then
  # The team into the config, new or kept: its `team = ...` line (one is added if it has none).
  on_target sh -c "f=/etc/phil/phil.toml; grep -q '^team *=' \$f || sed -i '1i team = 0' \$f; sed -i 's/^team *=.*/team = $TEAM/' \$f"
fi
on_target install -m 0644 "$SRC_UNIT" "/etc/systemd/system/$SERVICE"
on_target systemctl daemon-reload
on_target systemctl enable "$SERVICE"
on_target systemctl restart "$SERVICE"
on_target systemctl is-active "$SERVICE"

note "== done"
note "phil-coproc runs as the systemd service $SERVICE with /etc/phil/phil.toml."
if [ "$CONTROLLER" = systemcore ]; then
  note "Logs: journalctl -u $SERVICE -f.  Robot code: phil.start(TEAM, \"127.0.0.1\") (the gateway"
  note "listens on 127.0.0.1:5808 only)."
else
  note "Logs: journalctl -u $SERVICE -f.  Check the link from a laptop: phil-latency --team TEAM"
fi
[ "$DRY_RUN" -eq 1 ] && note "(dry run: nothing was built, installed or contacted)"
exit 0
