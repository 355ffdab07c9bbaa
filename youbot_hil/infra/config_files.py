"""Config files: TOML read into pydantic sections, errors as ``file: field: reason`` lines.

Every process of the system (daemon, recorder, emulator) reads one TOML file whose tables are
sections owned by the parts that use them (``[can]`` by the bus opener, ``[canopen]`` by the
master, ``[loop]`` by the manager...). A section rejects unknown keys and non-finite numbers; a
relative path in a file means relative to that file's folder, and a shipped data file (an EDS)
named by a path that does not exist there is found in the package's own data.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError, ValidationInfo

#: the data files shipped with the package: EDS files, the default config, the Foxglove layout
DATA_DIR = Path(str(resources.files("youbot_hil") / "configs"))


def data_file(name: str) -> Path:
    """A shipped data file by name (absolute, wherever pip put the package)."""
    return DATA_DIR / name


def _relative_to_file(v: Path, info: ValidationInfo) -> Path:
    """A relative path in a config file means: relative to that file's folder."""
    base = (info.context or {}).get("base")
    return v if v.is_absolute() or base is None else (Path(base) / v).resolve()


def _relative_or_packaged(v: Path, info: ValidationInfo) -> Path:
    """A relative path to a data file: next to the config file if it is there, else the packaged file
    of that name (so a copied config that names ``youbot_drive.eds`` still finds it)."""
    if v.is_absolute():
        return v
    near = _relative_to_file(v, info)
    shipped = data_file(v.name)
    return shipped if not near.exists() and shipped.is_file() else near


ConfigPath = Annotated[Path, AfterValidator(_relative_to_file)]
#: a path to a data file the package ships (an EDS): relative to the config file, else the packaged one
DataPath = Annotated[Path, AfterValidator(_relative_or_packaged)]


class Section(BaseModel):
    """Base of every config section: unknown keys and non-finite numbers are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ConfigError(Exception):
    """A config file that cannot be used; str() is one ``file: field: reason`` line per problem."""


M = TypeVar("M", bound=BaseModel)


def format_errors(source: str, err: ValidationError) -> str:
    """One ``file: field: reason`` line per pydantic error.

    A check across sections raises ValueError("section.field: reason") and is reported under that
    field, not as a top-level error.
    """
    lines = []
    for e in err.errors(include_url=False, include_input=False):
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if not loc and ": " in msg and " " not in msg.split(": ", 1)[0]:
            loc, msg = msg.split(": ", 1)
        lines.append(f"{source}: {loc or '(top level)'}: {msg}")
    return "\n".join(lines)


def parse_config(
    model: type[M],
    data: dict[str, Any],
    source: str,
    overrides: dict[str, Any] | None = None,
    base: Path | None = None,
) -> M:
    """Validate a dict (from TOML) into model; ConfigError with ``file: field: reason`` lines.

    Relative paths are resolved against ``base`` (the config file's folder).
    """
    if overrides:
        data = {**data, **overrides}
    try:
        return model.model_validate(data, context={"base": base})
    except ValidationError as err:
        raise ConfigError(format_errors(source, err)) from None


def load_config(model: type[M], path: Path | None, overrides: dict[str, Any] | None = None) -> M:
    """Load and validate a TOML file (None: the embedded defaults)."""
    if path is None:
        return parse_config(model, {}, "(defaults)", overrides)
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{source}: (file): {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{source}: (file): not UTF-8 text ({err.reason})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: (syntax): {err}") from None
    return parse_config(model, data, source, overrides, base=Path(path).resolve().parent)
