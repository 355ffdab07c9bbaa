"""``youbot-hil export --candump``: a recording's CAN frames as a ``candump -L`` log.

One line per frame, ``(SECONDS.MICROSECONDS) INTERFACE ID#DATA``, exactly as can-utils' candump
writes it (3 hex digits for a standard identifier, 8 for an extended one, ``R`` and the length
for a remote frame, ``##`` and the flags for CAN FD), so can-utils (canplayer, log2asc) and
python-can's LogReader read it. The time is the bus timestamp.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

from youbot_hil.record.reader import Recording
from youbot_hil.record.schemas import CAN_TOPIC

CAN_ERR_FLAG: Final = 0x20000000
CANFD_BRS: Final = 0x01
CANFD_ESI: Final = 0x02


def candump_line(frame: dict[str, Any], interface: str, fallback_ns: int = 0) -> str:
    """One CanFrame (decoded JSON) as a candump -L line."""
    us = round(frame["timestamp"] * 1e6) if frame["timestamp"] > 0 else fallback_ns // 1000
    sec, usec = divmod(us, 1_000_000)
    ident: int = frame["id"]
    if frame["error"]:
        head = f"{ident | CAN_ERR_FLAG:08X}"
    elif frame["extended"]:
        head = f"{ident:08X}"
    else:
        head = f"{ident:03X}"
    data: str = frame["data"].upper()
    if frame["rtr"]:
        body = "R" + (f"{frame['dlc']:X}" if frame["dlc"] else "")
    elif frame["fd"]:
        flags = (CANFD_BRS if frame["brs"] else 0) | (CANFD_ESI if frame["esi"] else 0)
        body = f"#{flags:X}{data}"
    else:
        body = data
    return f"({sec:010d}.{usec:06d}) {interface} {head}#{body}\n"


def export_candump(path: Path, out: Path, interface: str = "can0") -> int:
    """Write every recorded frame of path to out; the number of frames."""
    n = 0
    with open(out, "w", encoding="ascii") as f:
        for m in Recording(path).messages([CAN_TOPIC]):
            f.write(candump_line(m.json(), interface, m.log_time))
            n += 1
    return n
