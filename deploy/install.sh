#!/usr/bin/env bash
# Install youbot-hil on a robot PC (or a bench): venv, configs, systemd units, system user.
#
#   sudo deploy/install.sh [--bench] [--networkd] [--repo PATH] [--root DIR] [--no-venv] [--pip-arg ARG]...
#
# What it does (idempotent: a second run changes nothing that is already right):
#   1. a venv under /opt/youbot-hil/venv with the project pip-installed from --repo (default: the
#      repository holding this script); EDS files, docs and reference files under /opt/youbot-hil/share;
#   2. the configs under /etc/youbot-hil/, NEVER overwriting one that exists: a changed shipped
#      config is installed beside it as FILE.dist for the operator to merge;
#      Zenoh credentials, made once with random passwords: zenoh-users.txt (the router's
#      user:password dictionary, 0600 root), daemon.password and recorder.password (0640 root:youbot-hil);
#   3. the units into /etc/systemd/system (these are software: always replaced; local changes
#      belong in drop-ins made with `systemctl edit UNIT`);
#   4. the system user youbot-hil (systemd-sysusers, or useradd where sysusers is missing);
#   5. `systemctl daemon-reload` when systemd runs, then it prints the next steps. It enables nothing.
#
# Options:
#   --bench        a bench: the daemon and recorder run against the emulator on vcan0 (drop-ins);
#                  youbot-hil-can0.service is not installed
#   --networkd     bring can0 up with systemd-networkd (files into /etc/systemd/network) instead
#                  of youbot-hil-can0.service
#   --repo PATH    the youbot-hil source tree to install (default: this script's repository)
#   --root DIR     install into DIR instead of / (a dry install for tests and packaging): no
#                  daemon-reload; the user goes into DIR/etc/passwd (systemd-sysusers --root)
#   --no-venv      do not create or update the venv
#   --python PY    interpreter for the venv (default: python3)
#   --pip-arg ARG  extra argument for `pip install` (repeatable), e.g. --pip-arg=--no-deps
set -Eeuo pipefail

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO_DIR="$(cd "${SCRIPT_DIR}/.." && pwd)"
ROOT=""
BENCH=0
NETWORKD=0
WITH_VENV=1
PYTHON=python3
PIP_ARGS=()

PREFIX=/opt/youbot-hil
CONF=/etc/youbot-hil
UNITDIR=/etc/systemd/system
NETDIR=/etc/systemd/network
USER_NAME=youbot-hil

log() { printf '[install] %s\n' "$*"; }
warn() { printf '[install] WARNING: %s\n' "$*" >&2; }
die() { printf '[install] ERROR: %s\n' "$*" >&2; exit 1; }
usage() { sed -n '2,/^set -Eeuo/{/^set -Eeuo/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"; }

while [[ $# -gt 0 ]]; do
    case "$1" in
        --bench) BENCH=1 ;;
        --networkd) NETWORKD=1 ;;
        --repo) [[ $# -ge 2 ]] || die "--repo needs a path"; REPO_DIR="$(cd "$2" && pwd)"; shift ;;
        --repo=*) REPO_DIR="$(cd "${1#--repo=}" && pwd)" ;;
        --root) [[ $# -ge 2 ]] || die "--root needs a directory"; ROOT="$2"; shift ;;
        --root=*) ROOT="${1#--root=}" ;;
        --no-venv) WITH_VENV=0 ;;
        --python) [[ $# -ge 2 ]] || die "--python needs an interpreter"; PYTHON="$2"; shift ;;
        --python=*) PYTHON="${1#--python=}" ;;
        --pip-arg) [[ $# -ge 2 ]] || die "--pip-arg needs an argument"; PIP_ARGS+=("$2"); shift ;;
        --pip-arg=*) PIP_ARGS+=("${1#--pip-arg=}") ;;
        -h|--help) usage; exit 0 ;;
        *) die "unknown option: $1 (see --help)" ;;
    esac
    shift
done

if [[ -n "${ROOT}" ]]; then
    mkdir -p "${ROOT}"
    ROOT="$(cd "${ROOT}" && pwd)"
    [[ "${ROOT}" != "/" ]] || ROOT=""
fi
[[ -n "${ROOT}" || "$(id -u)" -eq 0 ]] || die "installing into / needs root (or use --root DIR for a dry install)"
[[ -f "${REPO_DIR}/pyproject.toml" && -d "${REPO_DIR}/youbot_hil" ]] || die "${REPO_DIR} is not a youbot-hil source tree"
[[ -d "${REPO_DIR}/deploy/systemd" ]] || die "${REPO_DIR}/deploy/systemd is missing"
DEPLOY="${REPO_DIR}/deploy"
log "source: ${REPO_DIR}"
log "target: ${ROOT:-/}$([[ ${BENCH} -eq 1 ]] && printf ' (bench)')$([[ ${NETWORKD} -eq 1 ]] && printf ' (networkd)')"

# ---------------------------------------------------------------- helpers
changed=0
# put SRC at DEST (mode MODE), replacing it when it differs: for software, not for configs
put_file() {
    local src="$1" dest="$2" mode="$3"
    mkdir -p "$(dirname "${dest}")"
    if [[ -f "${dest}" ]] && cmp -s "${src}" "${dest}"; then
        chmod "${mode}" "${dest}"
        return 0
    fi
    install -m "${mode}" "${src}" "${dest}"
    log "installed ${dest#"${ROOT}"}"
    changed=1
}
# a config: never overwrite; a differing shipped version goes beside it as DEST.dist
put_config() {
    local src="$1" dest="$2" mode="$3"
    mkdir -p "$(dirname "${dest}")"
    if [[ ! -e "${dest}" ]]; then
        install -m "${mode}" "${src}" "${dest}"
        log "installed ${dest#"${ROOT}"}"
    elif cmp -s "${src}" "${dest}"; then
        rm -f "${dest}.dist"
    elif [[ -f "${dest}.dist" ]] && cmp -s "${src}" "${dest}.dist"; then
        log "${dest#"${ROOT}"}: local version kept; ${dest#"${ROOT}"}.dist still waits to be merged"
    else
        install -m "${mode}" "${src}" "${dest}.dist"
        warn "${dest#"${ROOT}"} exists and differs from the shipped one: kept it, new version is ${dest#"${ROOT}"}.dist"
    fi
}
# remove DEST if it is the shipped SRC (it belongs to another layout); warn if it was changed
remove_ours() {
    local src="$1" dest="$2"
    [[ -e "${dest}" ]] || return 0
    if cmp -s "${src}" "${dest}"; then
        rm -f "${dest}"
        rmdir "$(dirname "${dest}")" 2>/dev/null || true
        log "removed ${dest#"${ROOT}"} (not part of this layout)"
        changed=1
    else
        warn "${dest#"${ROOT}"} is not part of this layout but was changed locally: left in place"
    fi
}
gen_password() { "${PYTHON}" -c 'import secrets; print(secrets.token_urlsafe(24))'; }
# the gid of the youbot-hil group in the target, empty if unknown
target_gid() {
    local group_file="${ROOT}/etc/group"
    [[ -f "${group_file}" ]] || return 0
    awk -F: -v g="${USER_NAME}" '$1 == g {print $3; exit}' "${group_file}"
}
# root-owned, readable by the youbot-hil group (when the group exists and we may chown)
chown_group() {
    local f="$1" gid
    [[ "$(id -u)" -eq 0 ]] || return 0
    gid="$(target_gid)"
    if [[ -n "${gid}" ]]; then chown "0:${gid}" "${f}"; else warn "no group ${USER_NAME} yet: ${f#"${ROOT}"} stays root:root"; fi
}

# ---------------------------------------------------------------- 4 (first: files below need the group)
sysusers_src="${DEPLOY}/sysusers.d/youbot-hil.conf"
put_file "${sysusers_src}" "${ROOT}/etc/sysusers.d/youbot-hil.conf" 0644
if command -v systemd-sysusers >/dev/null; then
    if [[ -n "${ROOT}" ]]; then
        systemd-sysusers --root="${ROOT}" "${ROOT}/etc/sysusers.d/youbot-hil.conf"
    else
        systemd-sysusers /etc/sysusers.d/youbot-hil.conf
    fi
    log "system user ${USER_NAME}: $(awk -F: -v u="${USER_NAME}" '$1 == u {print "uid " $3 ", gid " $4}' "${ROOT}/etc/passwd")"
elif [[ -z "${ROOT}" ]]; then
    if ! id "${USER_NAME}" >/dev/null 2>&1; then
        useradd --system --user-group --no-create-home --home-dir /var/lib/youbot-hil \
            --shell /usr/sbin/nologin --comment "youBot HIL controller" "${USER_NAME}"
        log "created system user ${USER_NAME} (useradd)"
    fi
else
    warn "systemd-sysusers not found: no user ${USER_NAME} in ${ROOT}/etc/passwd"
fi

# ---------------------------------------------------------------- 1: venv and shared files
venv="${ROOT}${PREFIX}/venv"
if [[ ${WITH_VENV} -eq 1 ]]; then
    if [[ ! -x "${venv}/bin/python" ]]; then
        log "creating venv ${venv#"${ROOT}"}"
        "${PYTHON}" -m venv "${venv}"
    fi
    log "pip install ${REPO_DIR} ${PIP_ARGS[*]}"
    PIP_DISABLE_PIP_VERSION_CHECK=1 "${venv}/bin/pip" install --quiet ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} "${REPO_DIR}"
    for exe in youbot-hil firmware-sim; do
        [[ -x "${venv}/bin/${exe}" ]] || die "the venv has no ${exe} after pip install"
    done
    log "venv: $("${venv}/bin/python" -c 'import youbot_hil; print("youbot_hil", youbot_hil.__version__)')"
else
    log "venv: skipped (--no-venv)"
fi
share="${ROOT}${PREFIX}/share"
for eds in "${REPO_DIR}"/configs/*.eds; do put_file "${eds}" "${share}/eds/$(basename "${eds}")" 0644; done
[[ -f "${REPO_DIR}/docs/operations.md" ]] && put_file "${REPO_DIR}/docs/operations.md" "${share}/doc/operations.md" 0644
for f in "${DEPLOY}"/networkd/*; do put_file "${f}" "${share}/networkd/$(basename "${f}")" 0644; done
for f in "${DEPLOY}"/etc/*; do put_file "${f}" "${share}/etc/$(basename "${f}")" 0644; done

# ---------------------------------------------------------------- 2: configs and credentials
mkdir -p "${ROOT}${CONF}"
chmod 0755 "${ROOT}${CONF}"
for f in "${DEPLOY}"/etc/*; do put_config "${f}" "${ROOT}${CONF}/$(basename "${f}")" 0644; done

users="${ROOT}${CONF}/zenoh-users.txt"
if [[ ! -e "${users}" ]]; then
    umask_was="$(umask)"
    umask 077
    # no comment lines: Zenoh reads every line as user:password
    for u in operator viewer daemon recorder; do printf '%s:%s\n' "${u}" "$(gen_password)"; done >"${users}"
    umask "${umask_was}"
    log "created ${users#"${ROOT}"} with random passwords for operator, viewer, daemon, recorder"
fi
chmod 0600 "${users}"
for u in daemon recorder; do
    pwfile="${ROOT}${CONF}/${u}.password"
    if [[ ! -e "${pwfile}" ]]; then
        pw="$(awk -F: -v u="${u}" '$1 == u {sub(/^[^:]*:/, ""); print; exit}' "${users}")"
        if [[ -z "${pw}" ]]; then
            warn "${users#"${ROOT}"} has no user ${u}: add '${u}:PASSWORD' to it and write PASSWORD to ${pwfile#"${ROOT}"}"
            continue
        fi
        (umask 077 && printf '%s\n' "${pw}" >"${pwfile}")
        log "created ${pwfile#"${ROOT}"}"
    fi
    chmod 0640 "${pwfile}"
    chown_group "${pwfile}"
done

# ---------------------------------------------------------------- 3: units
units=(youbot-hil.service youbot-hil-router.service youbot-hil-record.service
    youbot-hil-vcan0.service youbot-hil-sim.service)
for u in "${units[@]}"; do put_file "${DEPLOY}/systemd/${u}" "${ROOT}${UNITDIR}/${u}" 0644; done
can0_src="${DEPLOY}/systemd/youbot-hil-can0.service"
can0_dest="${ROOT}${UNITDIR}/youbot-hil-can0.service"
if [[ ${BENCH} -eq 1 || ${NETWORKD} -eq 1 ]]; then
    remove_ours "${can0_src}" "${can0_dest}"
else
    put_file "${can0_src}" "${can0_dest}" 0644
fi
for src in "${DEPLOY}"/systemd/bench/*.service.d/*.conf; do
    rel="${src#"${DEPLOY}/systemd/bench/"}"
    if [[ ${BENCH} -eq 1 ]]; then
        put_file "${src}" "${ROOT}${UNITDIR}/${rel}" 0644
    else
        remove_ours "${src}" "${ROOT}${UNITDIR}/${rel}"
    fi
done
for src in "${DEPLOY}"/networkd/*; do
    if [[ ${NETWORKD} -eq 1 ]]; then
        put_file "${src}" "${ROOT}${NETDIR}/$(basename "${src}")" 0644
    else
        remove_ours "${src}" "${ROOT}${NETDIR}/$(basename "${src}")"
    fi
done

# ---------------------------------------------------------------- 5: reload, next steps
if [[ -z "${ROOT}" && -d /run/systemd/system ]]; then
    systemctl daemon-reload
    log "systemctl daemon-reload"
elif [[ -z "${ROOT}" ]]; then
    warn "systemd is not running here: no daemon-reload"
fi
[[ ${changed} -eq 1 ]] || log "software files were already up to date"

if [[ ${BENCH} -eq 1 ]]; then
    services="youbot-hil-router youbot-hil-vcan0 youbot-hil-sim youbot-hil-record youbot-hil"
    config="${CONF}/youbot-bench.toml"
else
    services="youbot-hil-router youbot-hil-record youbot-hil"
    [[ ${NETWORKD} -eq 1 ]] || services="youbot-hil-can0 ${services}"
    config="${CONF}/youbot.toml"
fi
cat <<EOF

Next steps (docs/operations.md, installed as ${PREFIX}/share/doc/operations.md):
  1. Set this robot's address in ${CONF}/zenoh-router.json5 (listen endpoints) and its name
     (robot = ...) in ${config} and ${CONF}/recorder$([[ ${BENCH} -eq 1 ]] && printf -- '-bench').toml; merge any *.dist file.
  2. Check the configs:
       ${PREFIX}/venv/bin/youbot-hil config check ${config}
       ${PREFIX}/venv/bin/youbot-hil router --check --config ${CONF}/zenoh-router.json5 --usrpwd-dictionary ${CONF}/zenoh-users.txt
  3. Give the operator and viewer passwords (sudo grep -E '^(operator|viewer):' ${CONF}/zenoh-users.txt)
     to the stations, each in a password file of its own (chmod 600).
  4. Start and enable: systemctl enable --now ${services}
  5. Watch: journalctl -u youbot-hil -f ; systemctl status youbot-hil ;
     youbot-hil status --connect tcp/ROBOT_ADDRESS:7447 --user viewer --password-file FILE
EOF
