"""Human-readable tables of results (rich), for the terminal side of every command."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rich.console import Console
from rich.table import Table


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def print_table(title: str, data: Mapping[str, Any], console: Console | None = None) -> None:
    """Two columns: field and value."""
    t = Table(title=title, show_header=False)
    t.add_column("field", style="bold")
    t.add_column("value")
    for k, v in data.items():
        text = ", ".join(f"{a}={_fmt(b)}" for a, b in v.items()) if isinstance(v, Mapping) else _fmt(v)
        t.add_row(k, text)
    (console or Console()).print(t)


def print_rows(
    title: str, rows: Sequence[Mapping[str, Any]], columns: Sequence[str], console: Console | None = None
) -> None:
    """One row per result, the given columns."""
    t = Table(title=title)
    for c in columns:
        t.add_column(c)
    for r in rows:
        t.add_row(*[_fmt(r.get(c, "")) for c in columns])
    (console or Console()).print(t)
