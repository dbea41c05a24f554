"""Progress reporting. Stages take ``progress: Callable[[int, int], None] | None`` (done, total);
the CLI makes one with ``progress_bar``."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

ProgressFn = Callable[[int, int | None], None]  # (done, total); total None while unknown


@contextlib.contextmanager
def progress_bar(description: str) -> Iterator[ProgressFn]:
    """Yield a ``(done, total)`` callback drawing a bar on stderr (silent when stderr is not a terminal)."""
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=not sys.stderr.isatty(),
        transient=False,
    )
    task = bar.add_task(description, total=None)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    with bar:
        yield update
