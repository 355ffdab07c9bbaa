"""Human-readable tables of results, for the terminal side of every command.

With the ``tools`` extra installed they are rich tables; without it (a robot PC that only runs the
daemon), plain aligned text, so every command still answers.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

HAVE_RICH = importlib.util.find_spec("rich") is not None


def need(module: str, what: str) -> str | None:
    """None if module can be imported, else the one line that says how to get it."""
    if importlib.util.find_spec(module) is not None:
        return None
    return f"{what} needs {module}: pip install 'youbot-hil[tools]'"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v)
    if isinstance(v, Mapping):
        return ", ".join(f"{a}={_fmt(b)}" for a, b in v.items())
    return str(v)


def print_table(title: str, data: Mapping[str, Any]) -> None:
    """Two columns: field and value."""
    if not HAVE_RICH:
        print(title)
        width = max((len(k) for k in data), default=0)
        for k, v in data.items():
            print(f"  {k:<{width}}  {_fmt(v)}")
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, show_header=False)
    t.add_column("field", style="bold", no_wrap=True)
    t.add_column("value", overflow="fold")
    for k, v in data.items():
        t.add_row(k, _fmt(v))
    Console().print(t)


def print_rows(
    title: str, rows: Sequence[Mapping[str, Any]], columns: Sequence[str], whole: Sequence[str] = ()
) -> None:
    """One row per result, the given columns; a cell never truncates (it wraps); the columns in whole
    get the width of their longest cell first (names that should read as one piece)."""
    if not HAVE_RICH:
        print(title)
        cells = [[_fmt(r.get(c, "")) for c in columns] for r in rows]
        widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
        print("  " + "  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
        for row in cells:
            print("  " + "  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title)
    for c in columns:
        t.add_column(
            c,
            overflow="fold",
            no_wrap=c in whole,
            min_width=max([len(c)] + [len(_fmt(r.get(c, ""))) for r in rows]) if c in whole else None,
        )
    for r in rows:
        t.add_row(*[_fmt(r.get(c, "")) for c in columns])
    Console().print(t)


#: a recording tool shows its progress once it has run this long
PROGRESS_AFTER_S = 2.0


@contextmanager
def file_progress(what: str, after_s: float = PROGRESS_AFTER_S) -> Iterator[Callable[[int, int], None] | None]:
    """A progress callback (bytes read, file size) for a reader: a rich bar on stderr (stdout stays the
    tool's answer), shown only on a terminal and only once the work has taken after_s; None without rich."""
    if not HAVE_RICH:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    bar = Progress(
        TextColumn(what), BarColumn(), DownloadColumn(), TimeRemainingColumn(), console=console, transient=True
    )
    start = time.monotonic()
    task: list[Any] = []

    def update(done: int, total: int) -> None:
        if not task:
            if not console.is_terminal or time.monotonic() - start < after_s:
                return
            bar.start()
            task.append(bar.add_task(what, total=total))
        bar.update(task[0], completed=done, total=total)

    try:
        yield update
    finally:
        if task:
            bar.stop()
