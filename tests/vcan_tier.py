"""Run the vcan tier: natively where vcan0 can be made, else in a VM, else say why not.

    python tests/vcan_tier.py [PYTEST ARGS...]

Native first (a robot PC or a CI runner whose kernel has vcan: modprobe vcan, ip link add),
then the virtme-ng VM of tests/vm/vcan_vm.py (this project's machines: no CAN in the kernel).
Where neither is possible the tier is skipped with a message that says why and how to enable
it; it is never skipped silently. The exit code is pytest's.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests" / "vm"))

from vcan_vm import native_vcan, run_in_vm, vm_ready  # noqa: E402


def main(args: list[str]) -> int:
    # conformance first: its emulator runs in the test process, and is gone before the topology starts
    files = ["tests/test_conformance.py", "tests/test_vcan.py"]
    pytest = [sys.executable, "-m", "pytest", "-m", "vcan", "-p", "no:cacheprovider", "-s", *files, *args]
    native, why_native = native_vcan()
    if native:
        print(f"vcan tier: native ({why_native})", flush=True)
        return subprocess.call(pytest, cwd=REPO)
    ready, why_vm = vm_ready()
    if not ready:
        print(
            f"vcan tier SKIPPED: no vcan here ({why_native}) and no VM ({why_vm}). "
            "To enable it: run as root on a kernel with vcan, or run sudo .ci/install-vm-deps.sh",
            flush=True,
        )
        return 0
    print(f"vcan tier: in a VM ({why_vm}); native not possible: {why_native}", flush=True)
    # VCAN_TIER_KEEP=1 keeps the guest's folder (daemon logs, pytest's tmp) for a post-mortem
    keep = os.environ.get("VCAN_TIER_KEEP") == "1"
    with (
        contextlib.nullcontext(tempfile.mkdtemp(prefix="vcan-tier-"))
        if keep
        else tempfile.TemporaryDirectory(prefix="vcan-tier-") as rw
    ):
        if keep:
            print(f"vcan tier: keeping {rw}", flush=True)
        cmd = " ".join(pytest[1:]).replace("-m pytest", "-m pytest --basetemp " + rw + "/pytest", 1)
        res = run_in_vm(
            f"{sys.executable} {cmd}",
            rwdir=Path(rw),
            timeout_s=float(os.environ.get("VCAN_TIER_TIMEOUT", "1500")),
            env={"YOUBOT_HIL_VM": "1", "HYPOTHESIS_STORAGE_DIRECTORY": rw + "/hyp"},
        )
        print(res.stdout, end="")
        print(res.stderr, end="", file=sys.stderr)
        print(f"vcan tier: exit {res.returncode} (VM boot {res.boot_s:.0f} s, wall {res.wall_s:.0f} s)", flush=True)
        return res.returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
