"""The "vcan tier": run commands where a SocketCAN ``vcan0`` interface exists.

A machine whose kernel has CAN (robot PC, most CI runners) gets ``vcan0`` natively
(:func:`native_vcan`).  Where the kernel has no CAN (the project's dev/CI VMs), a command can
instead run inside a small virtual machine booted with virtme-ng (``vng``) under qemu TCG over a
read-only view of this machine's own root filesystem (:func:`run_in_vm`).  The VM's kernel,
qemu and friends are installed by ``sudo .ci/install-vm-deps.sh`` (:func:`vm_ready` tells).

Inside the VM (see docs/notes/vcan-vm.md for the measurements):

* ``/`` (hence the repo and its ``.venv``) is read-only; ``/tmp``, ``/home``, ``/var/tmp``,
  ``/run`` and ``/dev/shm`` are writable but live in guest RAM and vanish at power-off;
  ``rwdir`` (a host folder, mounted read-write at the same path) is the only way out.
* The guest console does not come back to the host, so the command's stdout, stderr and exit
  code are written to files in a run folder under ``rwdir`` and read back from there.
* The command runs with cwd = the repo and a clean environment (see :data:`GUEST_BASE_ENV`):
  the project venv first on ``PATH``, ``PYTHONDONTWRITEBYTECODE=1``, ``HOME``/``TMPDIR`` and
  Hypothesis' storage in guest ``/tmp``, plus ``VCAN_VM=1``, ``VCAN_VM_RWDIR`` and
  ``VCAN_VM_CHANNEL=vcan0``.  For pytest add ``-p no:cacheprovider`` (or
  ``-o cache_dir=$VCAN_VM_RWDIR/.pytest_cache``); write outputs that must survive to
  ``$VCAN_VM_RWDIR``.

CLI::

    python tests/vm/vcan_vm.py status
    python tests/vm/vcan_vm.py run [--timeout S] [--rwdir DIR] [--cpus N] [--memory 2G] -- CMD...
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO_DIR: Path = Path(__file__).resolve().parents[2]
VM_DIR: Path = REPO_DIR / ".vm"
VENV_DIR: Path = REPO_DIR / ".venv"
INSTALL_HINT = "run: sudo .ci/install-vm-deps.sh"
CHANNEL = "vcan0"

# Exit codes reported by run_in_vm / the CLI for things other than the command's own exit.
RC_TIMEOUT = 124
RC_SETUP_FAILED = 125

# Environment the command gets inside the guest (before the caller's ``env`` is laid on top).
GUEST_BASE_ENV: dict[str, str] = {
    "PATH": f"{VENV_DIR}/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
    "VIRTUAL_ENV": str(VENV_DIR),
    "HOME": "/tmp/vcan-vm-home",
    "TMPDIR": "/tmp",
    "XDG_CACHE_HOME": "/tmp/vcan-vm-home/.cache",
    "MPLCONFIGDIR": "/tmp/vcan-vm-home/.config/matplotlib",
    "HYPOTHESIS_STORAGE_DIRECTORY": "/tmp/vcan-vm-home/.hypothesis",
    "PYTHONDONTWRITEBYTECODE": "1",
    "PYTHONUNBUFFERED": "1",
    "LANG": "C.UTF-8",
    "TERM": "dumb",
    "VCAN_VM": "1",
    "VCAN_VM_CHANNEL": CHANNEL,
}


class VmError(RuntimeError):
    """The VM could not be run, or it died before the command's result was written."""


@dataclass(frozen=True)
class VmResult:
    """What a command run by :func:`run_in_vm` did."""

    returncode: int
    """The command's exit code; RC_TIMEOUT (124) when timed out (see ``timed_out``)."""
    stdout: str
    stderr: str
    boot_s: float
    """Host seconds from launching vng until the guest started our script (NaN if it never did)."""
    wall_s: float
    """Host seconds from launching vng until it exited (or was killed)."""
    timed_out: bool = False
    guest_uptime_s: float | None = None
    """Guest kernel uptime when our script started (kernel boot + virtme init)."""
    setup_s: float | None = None
    """Guest seconds spent on modprobe vcan + ip link add/up."""
    run_dir: Path | None = None
    """Folder under rwdir that holds guest.sh, stdout, stderr, rc, setup.log, vng.log."""
    vng_log: str = ""
    """vng/qemu's own host-side stdout+stderr (boot messages only with --verbose)."""


# --------------------------------------------------------------------------- native vcan


def _run(argv: Sequence[str], timeout_s: float = 30.0) -> tuple[int, str]:
    try:
        proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s, check=False)
    except FileNotFoundError:
        return 127, f"{argv[0]}: not found"
    except subprocess.TimeoutExpired:
        return 124, f"{shlex.join(argv)}: timed out after {timeout_s:.0f} s"
    return proc.returncode, (proc.stdout + proc.stderr).strip()


def _find_tool(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    for d in ("/usr/sbin", "/sbin", "/usr/bin", "/bin"):
        candidate = Path(d) / name
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    return None


def _link_is_up(channel: str) -> bool:
    try:
        flags = int((Path("/sys/class/net") / channel / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return False
    return bool(flags & 0x1)  # IFF_UP


def native_vcan(channel: str = CHANNEL) -> tuple[bool, str]:
    """Can this machine use ``channel`` (vcan0) natively?  Creates and raises it if needed.

    Needs Linux, and root unless the interface already exists and is up.  Returns (ok, reason).
    """
    if not sys.platform.startswith("linux"):
        return False, f"SocketCAN needs Linux (this is {sys.platform})"
    is_root = os.geteuid() == 0
    exists = (Path("/sys/class/net") / channel).exists()
    if not exists:
        if not is_root:
            return False, f"{channel} does not exist and creating it needs root"
        modprobe = _find_tool("modprobe")
        ip = _find_tool("ip")
        if ip is None:
            return False, "ip (iproute2) not found"
        if modprobe is not None:
            rc, out = _run([modprobe, "vcan"])
            # A kernel with vcan built in needs no module: let `ip link add` decide.
            modprobe_msg = f"modprobe vcan failed ({out or rc})" if rc != 0 else ""
        else:
            modprobe_msg = "modprobe not found"
        rc, out = _run([ip, "link", "add", "dev", channel, "type", "vcan"])
        if rc != 0 and not (Path("/sys/class/net") / channel).exists():
            why = f"ip link add dev {channel} type vcan failed: {out or rc}"
            if modprobe_msg:
                why = f"{modprobe_msg}; {why}"
            return False, f"kernel has no vcan ({why})"
    if not _link_is_up(channel):
        if not is_root:
            return False, f"{channel} is down and raising it needs root"
        ip = _find_tool("ip")
        if ip is None:
            return False, "ip (iproute2) not found"
        rc, out = _run([ip, "link", "set", "up", channel])
        if rc != 0:
            return False, f"ip link set up {channel} failed: {out or rc}"
    try:
        import can  # python-can is only needed here

        # Open and close only: no probe frame, so nothing else listening on the bus sees traffic.
        can.Bus(interface="socketcan", channel=channel).shutdown()
    except ImportError as exc:
        return False, f"python-can not importable: {exc}"
    except (OSError, can.CanError) as exc:
        return False, f"python-can socketcan bus on {channel} failed: {type(exc).__name__}: {exc}"
    return True, f"{channel} is up and python-can's socketcan bus opens it"


# --------------------------------------------------------------------------- VM readiness


@dataclass(frozen=True)
class VmPaths:
    qemu: str
    vng: str
    vmlinuz: Path
    release: str
    moddir: Path


def _find_vng() -> str | None:
    for d in (VENV_DIR / "bin", Path(sys.executable).parent):
        candidate = d / "vng"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    return shutil.which("vng")


def _vm_paths() -> tuple[VmPaths | None, list[str]]:
    missing: list[str] = []
    qemu = _find_tool("qemu-system-x86_64")
    if qemu is None:
        missing.append("qemu-system-x86_64 (apt package qemu-system-x86)")
    vng = _find_vng()
    if vng is None:
        missing.append("vng (pip package virtme-ng, in the project's dev extras)")
    elif not (Path(vng).parent / "virtme-run").exists() and shutil.which("virtme-run") is None:
        missing.append("virtme-run (comes with virtme-ng)")
    for tool, pkg in (("busybox", "busybox-static"), ("modprobe", "kmod"), ("ip", "iproute2")):
        if _find_tool(tool) is None:
            missing.append(f"{tool} (apt package {pkg})")
    release_file = VM_DIR / "kernel-release"
    release = release_file.read_text().strip() if release_file.is_file() else ""
    vmlinuz = VM_DIR / "kernel" / release / "boot" / f"vmlinuz-{release}"
    moddir = VM_DIR / "kernel" / release / "lib" / "modules" / release
    if not release:
        missing.append(f"unpacked VM kernel ({release_file} absent)")
    else:
        if not vmlinuz.is_file():
            missing.append(f"kernel image {vmlinuz}")
        elif not os.access(vmlinuz, os.R_OK):
            missing.append(f"read access to {vmlinuz} (Debian installs it 0600: run as root)")
        if not moddir.is_dir():
            missing.append(f"kernel modules {moddir}")
        elif not any(moddir.rglob("vcan.ko*")):
            missing.append(f"vcan module in {moddir}")
        link = Path("/lib/modules") / release
        if not (link / "modules.dep").is_file():
            missing.append(f"{link} with modules.dep (symlink to {moddir} + depmod {release})")
    if missing or qemu is None or vng is None:
        return None, missing
    return VmPaths(qemu=qemu, vng=vng, vmlinuz=vmlinuz, release=release, moddir=moddir), []


def vm_ready() -> tuple[bool, str]:
    """Are qemu, vng, the unpacked kernel and its modules present?  Returns (ok, reason)."""
    if not sys.platform.startswith("linux"):
        return False, f"the vcan VM needs a Linux host (this is {sys.platform})"
    paths, missing = _vm_paths()
    if paths is None:
        return False, "vcan VM not ready, missing: " + "; ".join(missing) + f" -- {INSTALL_HINT}"
    if not (VENV_DIR / "bin" / "python").exists():
        return False, f"project venv {VENV_DIR} absent (the guest runs commands with it)"
    return True, f"vcan VM ready: kernel {paths.release}, {paths.qemu} (TCG), {paths.vng}"


# --------------------------------------------------------------------------- running in the VM


def _guest_script(run_dir: Path, command: str, env: Mapping[str, str]) -> str:
    q = shlex.quote
    r = q(str(run_dir))
    env_args = " ".join(q(f"{k}={v}") for k, v in env.items())
    return f"""#!/bin/sh
# Written by tests/vm/vcan_vm.py; runs inside the vcan VM as root.
R={r}
read -r up _ </proc/uptime
echo "$up" >"$R/started.tmp" && mv "$R/started.tmp" "$R/started"
(
  set -e
  modprobe vcan
  [ -e /sys/class/net/{CHANNEL} ] || ip link add dev {CHANNEL} type vcan
  ip link set up {CHANNEL}
  ip link set up lo
  ip -br link
) >"$R/setup.log" 2>&1
setup_rc=$?
read -r up2 _ </proc/uptime
echo "$up2" >"$R/ready"
if [ "$setup_rc" -ne 0 ]; then
  echo "vcan setup failed (rc $setup_rc), see $R/setup.log" >"$R/stderr"
  echo {RC_SETUP_FAILED} >"$R/rc.tmp" && mv "$R/rc.tmp" "$R/rc"
  exit {RC_SETUP_FAILED}
fi
mkdir -p /tmp/vcan-vm-home/.cache /tmp/vcan-vm-home/.config
cd {q(str(REPO_DIR))} || exit {RC_SETUP_FAILED}
env -i {env_args} /bin/sh -c {q(command)} </dev/null >"$R/stdout" 2>"$R/stderr"
rc=$?
echo "$rc" >"$R/rc.tmp" && mv "$R/rc.tmp" "$R/rc"
sync
exit "$rc"
"""


def _read_text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8", errors="replace")
    except FileNotFoundError:
        return ""


def _read_float(path: Path) -> float | None:
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


class _Tail:
    """Follows a file that the guest appends to (through 9p) and hands new bytes to a callback."""

    def __init__(self, path: Path, name: str, sink: Callable[[str, bytes], None]) -> None:
        self.path, self.name, self.sink, self.pos = path, name, sink, 0

    def poll(self) -> None:
        try:
            with self.path.open("rb") as f:
                f.seek(self.pos)
                chunk = f.read()
        except FileNotFoundError:
            return
        if chunk:
            self.pos += len(chunk)
            self.sink(self.name, chunk)


def _kill_group(proc: subprocess.Popen[bytes], grace_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL, the process group led by ``proc`` (which we started)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=grace_s)
            return
        except subprocess.TimeoutExpired:
            continue


def run_in_vm(
    command: str,
    *,
    rwdir: Path,
    timeout_s: float,
    cpus: int = 2,
    memory: str = "2G",
    env: dict[str, str] | None = None,
    on_output: Callable[[str, bytes], None] | None = None,
    verbose: bool = False,
) -> VmResult:
    """Boot the vcan VM, bring ``vcan0`` (and ``lo``) up, run ``command`` with ``/bin/sh -c``.

    The command runs as root with cwd = the repo, the environment :data:`GUEST_BASE_ENV`
    updated with ``env`` (plus ``VCAN_VM_RWDIR``), and stdin = /dev/null.  Its stdout, stderr
    and exit code go to files in a new run folder under ``rwdir`` (created if absent; mounted
    read-write at the same path in the guest).  ``on_output(name, chunk)`` ("stdout"/"stderr")
    is called with output as it arrives.  ``timeout_s`` bounds the whole run (boot included):
    past it the vng/qemu process group is killed and the result has ``timed_out=True`` and
    returncode 124.  Raises :class:`VmError` if the VM is not ready or died without a result.
    """
    paths, missing = _vm_paths()
    if paths is None:
        raise VmError("vcan VM not ready, missing: " + "; ".join(missing) + f" -- {INSTALL_HINT}")
    rwdir = Path(rwdir).resolve()
    rwdir.mkdir(parents=True, exist_ok=True)
    run_dir = rwdir / f".vcan-vm-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    run_dir.mkdir()
    guest_env = dict(GUEST_BASE_ENV)
    guest_env["VCAN_VM_RWDIR"] = str(rwdir)
    if env:
        guest_env.update(env)
    script = run_dir / "guest.sh"
    script.write_text(_guest_script(run_dir, command, guest_env))
    script.chmod(0o755)

    argv = [
        paths.vng,
        "--disable-kvm",
        "--force-9p",
        "--qemu-opts=-cpu max",
        "--memory",
        memory,
        "--cpus",
        str(cpus),
        "--rwdir",
        str(rwdir),
        "--run",
        str(paths.vmlinuz),
        "--exec",
        f"/bin/sh {shlex.quote(str(script))}",
    ]
    if verbose:
        argv.insert(1, "--verbose")
    host_env = dict(os.environ)
    # vng runs `virtme-run` through the shell: it must be on PATH.
    host_env["PATH"] = f"{Path(paths.vng).parent}:{host_env.get('PATH', '/usr/bin:/bin')}"
    (run_dir / "vng.argv").write_text(shlex.join(argv) + "\n")

    tails = [_Tail(run_dir / n, n, on_output) for n in ("stdout", "stderr")] if on_output else []
    started_file = run_dir / "started"
    boot_s: float | None = None
    timed_out = False
    t0 = time.monotonic()
    with (run_dir / "vng.log").open("wb") as log:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=host_env,
            cwd=str(REPO_DIR),
            start_new_session=True,  # its own process group, so a timeout kills vng + qemu only
        )
        try:
            while True:
                try:
                    proc.wait(timeout=0.05)
                    break
                except subprocess.TimeoutExpired:
                    pass
                now = time.monotonic()
                if boot_s is None and started_file.exists():
                    boot_s = now - t0
                for tail in tails:
                    tail.poll()
                if now - t0 > timeout_s:
                    timed_out = True
                    _kill_group(proc)
                    break
        except BaseException:
            _kill_group(proc)
            raise
    wall_s = time.monotonic() - t0
    for tail in tails:
        tail.poll()
    if boot_s is None:
        # Finished between two polls (boot_s = wall_s), or never ran our script (NaN).
        boot_s = wall_s if started_file.exists() else float("nan")
    vng_log = _read_text(run_dir / "vng.log")
    stdout = _read_text(run_dir / "stdout")
    stderr = _read_text(run_dir / "stderr")
    guest_up = _read_float(started_file)
    ready = _read_float(run_dir / "ready")
    setup_s = None if guest_up is None or ready is None else ready - guest_up
    rc_text = _read_text(run_dir / "rc").strip()

    def result(returncode: int, err: str, timed: bool = False) -> VmResult:
        return VmResult(
            returncode=returncode,
            stdout=stdout,
            stderr=err,
            boot_s=boot_s,
            wall_s=wall_s,
            timed_out=timed,
            guest_uptime_s=guest_up,
            setup_s=setup_s,
            run_dir=run_dir,
            vng_log=vng_log,
        )

    if timed_out:
        note = f"\n[vcan_vm] timed out after {timeout_s:.0f} s: killed vng/qemu (pid {proc.pid})\n"
        return result(RC_TIMEOUT, stderr + note, timed=True)
    if not rc_text.lstrip("-").isdigit():
        raise VmError(
            f"VM exited (vng rc {proc.returncode}) without the command's exit code "
            f"(guest script {'started' if guest_up is not None else 'never started'}); "
            f"files in {run_dir}; vng log tail:\n{vng_log[-2000:]}"
        )
    returncode = int(rc_text)
    if returncode == RC_SETUP_FAILED and not (run_dir / "stdout").exists():
        stderr += "\n" + _read_text(run_dir / "setup.log")
    return result(returncode, stderr)


# --------------------------------------------------------------------------- CLI


def _cmd_status() -> int:
    native_ok, native_why = native_vcan()
    vm_ok, vm_why = vm_ready()
    print(f"native vcan: {'yes' if native_ok else 'no'} -- {native_why}")
    print(f"vcan VM:     {'yes' if vm_ok else 'no'} -- {vm_why}")
    return 0 if (native_ok or vm_ok) else 1


def _cmd_run(args: argparse.Namespace) -> int:
    cmd: list[str] = list(args.cmd)
    if cmd and cmd[0] == "--":
        cmd = cmd[1:]
    if not cmd:
        print("vcan_vm run: no command given (use: run [--timeout S] -- CMD...)", file=sys.stderr)
        return 2

    def sink(name: str, chunk: bytes) -> None:
        stream = sys.stdout if name == "stdout" else sys.stderr
        stream.buffer.write(chunk)
        stream.flush()

    tmp: str | None = None
    if args.rwdir is None:
        tmp = tempfile.mkdtemp(prefix="vcan-vm-")
        rwdir = Path(tmp)
    else:
        rwdir = Path(args.rwdir)
    try:
        result = run_in_vm(
            shlex.join(cmd),
            rwdir=rwdir,
            timeout_s=args.timeout,
            cpus=args.cpus,
            memory=args.memory,
            on_output=sink,
            verbose=args.verbose,
        )
    except VmError as exc:
        print(f"vcan_vm: {exc}", file=sys.stderr)
        return 2
    finally:
        if tmp is not None and not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    if result.timed_out:
        print(f"vcan_vm: timed out after {args.timeout:.0f} s", file=sys.stderr)
    print(
        f"vcan_vm: exit {result.returncode}, boot {result.boot_s:.1f} s, wall {result.wall_s:.1f} s"
        + (f", files in {result.run_dir}" if (args.keep or args.rwdir) else ""),
        file=sys.stderr,
    )
    return result.returncode


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vcan_vm.py", description=__doc__.split("\n\n")[0] if __doc__ else "")
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("status", help="print whether vcan0 is available natively and whether the VM is ready")
    run = sub.add_parser("run", help="run a command in the vcan VM (vcan0 up), exit with its code")
    run.add_argument("--timeout", type=float, default=180.0, help="seconds for the whole run, boot included")
    run.add_argument("--rwdir", default=None, help="host folder writable in the guest (default: a temp dir)")
    run.add_argument("--keep", action="store_true", help="keep the default temp rwdir")
    run.add_argument("--cpus", type=int, default=2)
    run.add_argument("--memory", default="2G")
    run.add_argument("--verbose", action="store_true", help="pass --verbose to vng (boot log in vng.log)")
    run.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD...")
    args = parser.parse_args(argv)

    def on_signal(signum: int, _frame: object) -> None:
        # Turn SIGTERM/SIGHUP into an exception so run_in_vm kills the VM it started.
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGHUP, on_signal)
    if args.what == "status":
        return _cmd_status()
    return _cmd_run(args)


if __name__ == "__main__":
    sys.exit(main())
