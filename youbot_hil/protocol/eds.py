"""EDS files, the one source of truth for both sides of the bus: read once, checked, errors that say why.

The master builds its codecs and SDO plan from them, the emulator its object dictionaries, and the
configuration check reads them before anything is opened. A file that is missing, not an EDS, or
lacks an object the PDO plan or the bring-up needs fails here with a reason, never later with a
traceback.
"""

from __future__ import annotations

import configparser
import contextlib
import functools
import io
from pathlib import Path

import canopen
from canopen import objectdictionary as odmod

#: objects the master reads or writes on every node, and on the drives and the pose sensor
COMMON_OBJECTS = (0x1000, 0x1008, 0x1017, 0x1018, 0x1800, 0x1801, 0x1A00, 0x1A01)
DRIVE_OBJECTS = (
    *COMMON_OBJECTS,
    *(0x1016, 0x1400, 0x1600, 0x6007, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x60FF),
)
POSE_OBJECTS = (*COMMON_OBJECTS, 0x2100, 0x2101, 0x2102)


class EdsError(ValueError):
    """An EDS file that cannot be used; str() names the file and the reason."""


@functools.lru_cache(maxsize=32)
def _import(path: str, mtime_ns: int, node_id: int) -> odmod.ObjectDictionary:
    with contextlib.redirect_stdout(io.StringIO()):  # canopen prints some of its complaints
        return canopen.import_od(path, node_id)


def load_eds(path: Path | str, node_id: int = 1, required: tuple[int, ...] = ()) -> odmod.ObjectDictionary:
    """The object dictionary of an EDS file for node_id; EdsError when it is unusable.

    Read once per file version (path and modification time): the config check, the master and
    the emulator share the parsed dictionary. Treat it as read-only.
    """
    p = Path(path)
    try:
        stat = p.stat()
    except OSError as err:
        raise EdsError(f"cannot read EDS {p}: {err.strerror or err}") from None
    if not p.is_file():
        raise EdsError(f"cannot read EDS {p}: not a file")
    try:
        od = _import(str(p), stat.st_mtime_ns, node_id)
    except (configparser.Error, OSError, ValueError, KeyError, UnicodeDecodeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise EdsError(f"cannot read EDS {p}: {first}") from None
    missing = [f"0x{i:04X}" for i in required if i not in od]
    if missing:
        raise EdsError(f"EDS {p} lacks object(s) {', '.join(missing)} that the master needs")
    return od
