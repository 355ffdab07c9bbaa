#!/usr/bin/env bash
# Install what tests/test_deploy_*.py need that pip cannot: systemd-analyze (to verify the units
# offline), systemd-sysusers (the install test's system user), the systemd-networkd and udevadm
# binaries (their key tables check the .network/.netdev and .link files), iproute2 and kmod (the
# units' ExecStart binaries), and shellcheck (the deploy scripts). Installing udev on a machine that
# does not boot with it starts nothing ("udev not started"). Debian 12, as root; idempotent: a second run only checks.
#
# The machine need not run systemd as PID 1: `systemd-analyze verify --root=DIR` works offline on
# unit files (the test builds DIR itself). Call it from .ci/run before `make test`:
#   bash deploy/ci-install-systemd-analyze.sh
# DEPLOY_SKIP_APT=1: only check, never run apt-get (fails if something is missing).
set -Eeuo pipefail

log() { printf '[ci-install-systemd-analyze] %s\n' "$*"; }
die() { printf '[ci-install-systemd-analyze] ERROR: %s\n' "$*" >&2; exit 1; }

# package -> a file it provides (checked, not guessed from the package state alone)
declare -A PROVIDES=(
    [systemd]=/usr/bin/systemd-analyze
    [iproute2]=/usr/sbin/ip
    [kmod]=/usr/sbin/modprobe
    [shellcheck]=/usr/bin/shellcheck
    [udev]=/usr/bin/udevadm
)

missing=()
for pkg in "${!PROVIDES[@]}"; do
    if [[ -x "${PROVIDES[${pkg}]}" ]]; then
        log "${pkg}: ${PROVIDES[${pkg}]} present"
    else
        missing+=("${pkg}")
    fi
done

if [[ ${#missing[@]} -gt 0 ]]; then
    [[ "${DEPLOY_SKIP_APT:-0}" != "1" ]] || die "DEPLOY_SKIP_APT=1 but missing: ${missing[*]}"
    [[ "$(id -u)" -eq 0 ]] || die "must run as root to apt-get install ${missing[*]}"
    command -v apt-get >/dev/null || die "apt-get not found: install ${missing[*]} by hand"
    log "apt-get update"
    apt-get update -qq
    log "apt-get install --no-install-recommends ${missing[*]}"
    # systemd's maintainer scripts cope with a machine where systemd is not PID 1
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

for pkg in "${!PROVIDES[@]}"; do
    [[ -x "${PROVIDES[${pkg}]}" ]] || die "${PROVIDES[${pkg}]} still missing after installing ${pkg}"
done
command -v systemd-sysusers >/dev/null || die "systemd-sysusers missing (package systemd)"
[[ -x /usr/lib/systemd/systemd-networkd ]] || die "/usr/lib/systemd/systemd-networkd missing (package systemd)"
[[ -f /usr/lib/systemd/system/sysinit.target ]] || die "/usr/lib/systemd/system has no sysinit.target"
log "$(systemd-analyze --version | head -n1)"
log "$(shellcheck --version | sed -n 2p)"
log "done"
