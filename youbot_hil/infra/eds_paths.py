"""The EDS file fields of config sections, for the daemon's [canopen] and the emulator alike.

A field of these types is resolved like every data file (next to the config, else the packaged
file) and then loaded and checked against the objects the project uses, so a missing or broken
EDS fails the config load with its file and field, before anything is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import AfterValidator

from youbot_hil.infra.config_files import DataPath
from youbot_hil.protocol.eds import DRIVE_OBJECTS, POSE_OBJECTS, load_eds
from youbot_hil.protocol.youbot import POSE_NODE_ID


def _drive(v: Path) -> Path:
    load_eds(v, 1, DRIVE_OBJECTS)  # EdsError (a ValueError) with the file and the reason
    return v


def _pose(v: Path) -> Path:
    load_eds(v, POSE_NODE_ID, POSE_OBJECTS)
    return v


DriveEds = Annotated[DataPath, AfterValidator(_drive)]
PoseEds = Annotated[DataPath, AfterValidator(_pose)]
