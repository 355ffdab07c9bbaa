#!/usr/bin/env bash
# Install what the "vcan tier" virtual machine needs (tests/vm/vcan_vm.py).
#
# Run as root on Debian 12 (CI, a developer machine).  Idempotent: a second run only checks.
#   - apt packages: qemu-system-x86 (no recommends), busybox-static, kmod, cpio, iproute2
#   - the Debian kernel that linux-image-amd64 depends on, fetched with `apt-get download`
#     and unpacked with `dpkg -x` into <repo>/.vm/kernel/<release>/ (gitignored)
#   - /lib/modules/<release> -> that unpacked modules dir (symlink), then `depmod <release>`
#   - <repo>/.vm/kernel-release: one line, the kernel release that tests/vm/vcan_vm.py boots
#
# Environment overrides:
#   VM_KERNEL_PKG   kernel package to use instead of what linux-image-amd64 depends on
#                   (e.g. linux-image-6.1.0-58-amd64)
#   VM_SKIP_APT=1   do not run apt-get install (packages are known to be there)
set -Eeuo pipefail

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO_DIR="$(cd "${SCRIPT_DIR}/.." && pwd)"
VM_DIR="${REPO_DIR}/.vm"
APT_PACKAGES=(qemu-system-x86 busybox-static kmod cpio iproute2)

log() { printf '[install-vm-deps] %s\n' "$*"; }
die() { printf '[install-vm-deps] ERROR: %s\n' "$*" >&2; exit 1; }
trap 'die "command failed (line ${LINENO}): ${BASH_COMMAND}"' ERR

[[ "$(id -u)" -eq 0 ]] || die "must run as root (try: sudo ${BASH_SOURCE[0]})"
command -v apt-get >/dev/null || die "apt-get not found: this script supports Debian only"
command -v dpkg >/dev/null || die "dpkg not found: this script supports Debian only"

log "repository: ${REPO_DIR}"
log "VM cache:   ${VM_DIR}"
mkdir -p "${VM_DIR}"

# ---------------------------------------------------------------- apt packages
apt_updated=0
apt_update_once() {
    if [[ ${apt_updated} -eq 0 ]]; then
        log "apt-get update"
        apt-get update -qq || die "apt-get update failed"
        apt_updated=1
    fi
}

missing=()
for pkg in "${APT_PACKAGES[@]}"; do
    if dpkg-query -W -f='${Status}' "${pkg}" 2>/dev/null | grep -q 'install ok installed'; then
        log "apt package ${pkg}: already installed"
    else
        missing+=("${pkg}")
    fi
done
if [[ ${#missing[@]} -gt 0 ]]; then
    [[ "${VM_SKIP_APT:-0}" == "1" ]] && die "VM_SKIP_APT=1 but packages are missing: ${missing[*]}"
    apt_update_once
    log "apt-get install --no-install-recommends ${missing[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" \
        || die "apt-get install failed for: ${missing[*]}"
fi
for tool in qemu-system-x86_64 busybox depmod modprobe cpio ip; do
    command -v "${tool}" >/dev/null || [[ -x "/usr/sbin/${tool}" || -x "/sbin/${tool}" ]] \
        || die "${tool} not found after installing packages"
done
log "qemu: $(qemu-system-x86_64 --version | head -n1)"

# ---------------------------------------------------------------- kernel package
resolve_kernel_pkg() {
    if [[ -n "${VM_KERNEL_PKG:-}" ]]; then
        printf '%s\n' "${VM_KERNEL_PKG}"
        return 0
    fi
    apt-cache depends linux-image-amd64 2>/dev/null \
        | awk '/^ *Depends: linux-image-[0-9]/ {print $2; exit}'
}
set_kernel_vars() {
    release="${kernel_pkg#linux-image-}"
    [[ "${release}" != "${kernel_pkg}" && -n "${release}" ]] \
        || die "unexpected kernel package name: '${kernel_pkg}'"
    kdir="${VM_DIR}/kernel/${release}"
    vmlinuz="${kdir}/boot/vmlinuz-${release}"
    moddir="${kdir}/lib/modules/${release}"
}
kernel_unpacked() { [[ -f "${kdir}/.unpacked" && -f "${vmlinuz}" && -d "${moddir}" ]]; }

kernel_pkg="$(resolve_kernel_pkg || true)"
if [[ -n "${kernel_pkg}" ]]; then set_kernel_vars; fi
if [[ -n "${kernel_pkg}" ]] && kernel_unpacked; then
    log "kernel package: ${kernel_pkg} (release ${release})"
    log "kernel already unpacked in ${kdir}"
else
    # Not cached yet: refresh the package lists first so the name and the download are current.
    apt_update_once
    kernel_pkg="$(resolve_kernel_pkg || true)"
    [[ -n "${kernel_pkg}" ]] || die "cannot tell which kernel package linux-image-amd64 depends on"
    set_kernel_vars
    log "kernel package: ${kernel_pkg} (release ${release})"
    if kernel_unpacked; then
        log "kernel already unpacked in ${kdir}"
    else
        dl="${VM_DIR}/download"
        rm -rf "${dl}" "${kdir}"
        mkdir -p "${dl}" "${kdir}"
        # let apt fetch as its unprivileged _apt user (avoids the "unsandboxed" warning)
        if id _apt >/dev/null 2>&1; then chown _apt "${dl}"; fi
        log "apt-get download ${kernel_pkg}"
        (cd "${dl}" && apt-get download -qq "${kernel_pkg}") || die "apt-get download ${kernel_pkg} failed"
        deb="$(find "${dl}" -maxdepth 1 -name '*.deb' -print -quit)"
        [[ -n "${deb}" ]] || die "apt-get download produced no .deb in ${dl}"
        log "dpkg -x $(basename "${deb}") ${kdir}"
        dpkg -x "${deb}" "${kdir}" || die "dpkg -x failed"
        [[ -f "${vmlinuz}" ]] || die "no ${vmlinuz} in ${deb}"
        [[ -d "${moddir}" ]] || die "no modules dir ${moddir} in ${deb}"
        rm -rf "${dl}"
        touch "${kdir}/.unpacked"
    fi
fi
for mod in vcan can can-raw can-dev; do
    find "${moddir}" -name "${mod}.ko*" -print -quit | grep -q . || die "kernel ${release} has no module ${mod}"
done
log "kernel modules vcan, can, can-raw, can-dev: present"

# ---------------------------------------------------------------- /lib/modules symlink + depmod
link="/lib/modules/${release}"
if [[ -L "${link}" ]]; then
    if [[ "$(readlink -f "${link}")" == "$(readlink -f "${moddir}")" ]]; then
        log "${link} already points to ${moddir}"
    else
        log "re-pointing ${link} (was $(readlink "${link}")) to ${moddir}"
        ln -sfn "${moddir}" "${link}"
    fi
elif [[ -e "${link}" ]]; then
    # A real directory: this kernel is installed on the machine itself; use it as it is.
    log "${link} is a real directory (kernel installed on this machine): leaving it"
else
    mkdir -p /lib/modules
    log "ln -s ${moddir} ${link}"
    ln -s "${moddir}" "${link}"
fi
if [[ -f "${link}/modules.dep" && "${link}/modules.dep" -nt "${kdir}/.unpacked" ]]; then
    log "depmod ${release}: modules.dep up to date"
else
    log "depmod ${release}"
    depmod "${release}" || die "depmod ${release} failed"
fi
modinfo -k "${release}" -F filename vcan >/dev/null 2>&1 || die "modinfo cannot find vcan for ${release} after depmod"

printf '%s\n' "${release}" >"${VM_DIR}/kernel-release.tmp"
mv -f "${VM_DIR}/kernel-release.tmp" "${VM_DIR}/kernel-release"
log "wrote ${VM_DIR}/kernel-release (${release})"

# ---------------------------------------------------------------- vng (python package, not apt)
vng="${REPO_DIR}/.venv/bin/vng"
if [[ -x "${vng}" ]]; then
    log "vng: ${vng}"
elif command -v vng >/dev/null; then
    log "vng: $(command -v vng)"
else
    log "NOTE: vng (virtme-ng) is not installed yet: it comes with the project's dev extras (pip install -e '.[dev]')"
fi
log "done: vmlinuz ${vmlinuz}"
