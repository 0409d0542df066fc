# Shared by deploy/rio.sh and deploy/coproc.sh (sourced, not run).
# shellcheck shell=bash
# shellcheck disable=SC2034  # REPO_ROOT, HOST, HOSTS, SCRIPT: globals shared with the sourcing script

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DRY_RUN=0
MISSING=()

# Prints a step, then runs it (unless --dry-run). Every command that changes anything goes
# through here, so a dry run shows all of them.
run() {
  printf '+'
  printf ' %q' "$@"
  printf '\n'
  if [ "$DRY_RUN" -eq 0 ]; then
    "$@"
  fi
}

note() { printf '%s\n' "$*"; }

die() {
  printf '%s: error: %s\n' "$SCRIPT" "$*" >&2
  exit 1
}

# need WHAT HINT: records a missing prerequisite and how to get it.
need() {
  MISSING+=("$1 -- $2")
  printf '  MISSING %s\n' "$1"
}

have() { printf '  ok      %s\n' "$1"; }

# After the checks: a dry run reports and goes on; a real run stops here, saying what to install.
check_missing() {
  if [ "${#MISSING[@]}" -eq 0 ]; then
    return 0
  fi
  if [ "$DRY_RUN" -eq 1 ]; then
    note "(dry run: a real run would stop here, missing ${#MISSING[@]} prerequisite(s))"
    return 0
  fi
  {
    printf '%s: missing prerequisites, nothing was built or copied:\n' "$SCRIPT"
    for m in "${MISSING[@]}"; do
      printf '  - %s\n' "$m"
    done
  } >&2
  exit 1
}

# valid_team N: FRC team numbers are 1..=25599 (10.TE.AM.x).
valid_team() {
  case "$1" in
    '' | *[!0-9]*) return 1 ;;
  esac
  [ "$1" -ge 1 ] && [ "$1" -le 25599 ]
}

# team_ip TEAM HOST_OCTET -> 10.TE.AM.HOST
team_ip() {
  printf '10.%d.%d.%d' $(($1 / 100)) $(($1 % 100)) "$2"
}

# systemcore_hosts [TEAM]: sets HOSTS to where a SystemCore answers, in the order to try them:
# its mDNS name robot.local, the robot network's 10.TE.AM.2 (with a team), USB (172.29.0.1 from
# Linux and macOS, 172.28.0.1 from Windows) and its own Wi-Fi access point 172.30.0.1
# (wpilibsuite/SystemCoreTesting README, "Systemcore Quick Start"; GradleRIO's SystemCore target
# tries robot.local and 10.TE.AM.2 too).
systemcore_hosts() {
  HOSTS=(robot.local)
  if [ -n "${1:-}" ]; then
    HOSTS+=("$(team_ip "$1" 2)")
  fi
  HOSTS+=(172.29.0.1 172.28.0.1 172.30.0.1)
}

# check_target TRIPLE: the Rust standard library for TRIPLE is installed.
check_target() {
  if ! command -v rustup >/dev/null 2>&1; then
    need "rustup" "install Rust with rustup (https://rustup.rs), then: rustup target add $1"
  elif rustup target list --installed 2>/dev/null | grep -qx "$1"; then
    have "rust target $1"
  else
    need "rust target $1" "rustup target add $1"
  fi
}

# find_linker VAR CANDIDATE...: sets VAR to the first candidate on PATH (or $VAR if already set).
find_linker() {
  local var="$1" c
  shift
  if [ -n "${!var:-}" ]; then
    return 0
  fi
  for c in "$@"; do
    if command -v "$c" >/dev/null 2>&1; then
      printf -v "$var" '%s' "$c"
      return 0
    fi
  done
  return 1
}

check_cmd() {
  if command -v "$1" >/dev/null 2>&1; then
    have "$1"
  else
    need "$1" "$2"
  fi
}

# ssh options for unattended steps: fail fast instead of asking for a password.
SSH_OPTS=(-o BatchMode=yes -o ConnectTimeout=5)

# pick_host USER HOST...: sets HOST to the first that answers ssh. Skipped in a dry run (which
# contacts nothing) and picks the first candidate there.
pick_host() {
  local user="$1" h
  shift
  if [ "$DRY_RUN" -eq 1 ]; then
    HOST="$1"
    note "  (dry run: would check that ssh ${user}@HOST answers, trying: $*)"
    return 0
  fi
  for h in "$@"; do
    if ssh "${SSH_OPTS[@]}" "${user}@${h}" true >/dev/null 2>&1; then
      HOST="$h"
      have "ssh ${user}@${h}"
      return 0
    fi
  done
  return 1
}

# run_ssh USER@HOST WORD...: runs WORD... there. ssh hands the remote shell one string, so each
# word is quoted once for it; the printed step is exactly that string.
run_ssh() {
  local dest="$1" cmd
  shift
  cmd="$(printf '%q ' "$@")"
  cmd="${cmd% }"
  printf '+ ssh %s %s %s\n' "${SSH_OPTS[*]}" "$dest" "$cmd"
  if [ "$DRY_RUN" -eq 0 ]; then
    # shellcheck disable=SC2029  # expanding here is the point: cmd is already quoted for there
    ssh "${SSH_OPTS[@]}" "$dest" "$cmd"
  fi
}

# Prints the comment block at the top of the script that sourced this file (its --help).
usage() {
  awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[1]}"
}
