"""``youbot-hil export``: a recording's CAN frames as a log file that CAN tools read.

Five formats: ``candump`` (can-utils' ``candump -L``: canplayer, log2asc), ``asc`` and ``blf``
(Vector), ``trc`` (PEAK) and ``csv`` (python-can's). ASC, BLF, TRC and CSV are written by
python-can's own writers (``can.io``), so they are what python-can, and the tools it is tested
against, read back. The candump log is written here line by line, exactly as candump -L prints a
frame (3 hex digits for a standard identifier, 8 for an extended one, ``R`` and the length for a
remote frame, ``##`` and the flags for CAN FD, seconds padded to 10 digits): python-can's
CanutilsLogWriter drops a remote frame's length. Each frame keeps its bus timestamp (the time the
recorder read it when the bus gave none).

What a format cannot hold is left out and counted: python-can's TRC writer takes no remote, error
or CAN FD frames, and CSV has no CAN FD flags. ASC keeps an error frame without its identifier and
data, and stores times from a start given in milliseconds: times between frames are exact to the
microsecond, their sum to the millisecond (python-can 4.6 writes that start wrong when its
milliseconds are below 100: the ASC writer here pads them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Final

import can

from youbot_hil.record.reader import Progress, Recording
from youbot_hil.record.schemas import CAN_TOPIC, can_message

CAN_ERR_FLAG: Final = 0x20000000
CANFD_BRS: Final = 0x01
CANFD_ESI: Final = 0x02


class _ASCWriter(can.ASCWriter):
    """python-can's ASC writer with the start time's milliseconds padded to 3 digits: python-can 4.6
    writes 19 ms as ``.19``, which every reader, python-can's own too, takes for 190 ms."""

    def _format_header_datetime(self, dt: datetime) -> str:
        return dt.strftime(self.FORMAT_DATE.format(f"{dt.microsecond // 1000:03d}"))


#: python-can's writer of each format but candump
_WRITERS: Final[dict[str, Callable[[Path], can.io.generic.MessageWriter]]] = {
    "asc": _ASCWriter,
    "blf": can.BLFWriter,
    "trc": can.TRCWriter,
    "csv": can.CSVWriter,
}
FORMATS: Final = ("candump", *_WRITERS)
#: the format of an output file by its suffix (the suffixes python-can's LogReader knows them by)
SUFFIXES: Final = {".log": "candump", ".asc": "asc", ".blf": "blf", ".trc": "trc", ".csv": "csv"}
#: the frames a format cannot hold
_LEFT_OUT: Final[dict[str, Callable[[can.Message], bool]]] = {
    "trc": lambda m: m.is_remote_frame or m.is_error_frame or m.is_fd,
    "csv": lambda m: m.is_fd,
}


@dataclass(frozen=True)
class Exported:
    """What an export wrote."""

    frames: int  #: frames written
    left_out: int  #: frames the format cannot hold


def format_of(out: Path) -> str | None:
    """The format an output file's suffix names, if any."""
    return SUFFIXES.get(out.suffix.lower())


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


def export_can(path: Path, out: Path, fmt: str, interface: str = "can0", progress: Progress | None = None) -> Exported:
    """Write every recorded frame of path to out in format fmt (one of FORMATS); interface names the
    bus on candump lines."""
    frames = Recording(path, progress).messages([CAN_TOPIC])
    n = 0
    if fmt == "candump":
        with open(out, "w", encoding="ascii") as f:
            for m in frames:
                f.write(candump_line(m.json(), interface, m.log_time))
                n += 1
        return Exported(n, 0)
    cannot = _LEFT_OUT.get(fmt)
    left_out = 0
    with _WRITERS[fmt](out) as writer:
        for m in frames:
            msg = can_message(m.json())
            if msg.timestamp <= 0.0:
                msg.timestamp = m.log_time / 1e9
            if cannot is not None and cannot(msg):
                left_out += 1
                continue
            writer.on_message_received(msg)
            n += 1
    return Exported(n, left_out)
