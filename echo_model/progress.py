"""Progress bars for long command-line work (render, replay, recover, export, eval, training).

One place decides when a bar is shown: on a terminal, unless the user asked for quiet. Logs,
pipes and CI get nothing, so captured output stays exactly what the command prints. Library
code takes a :class:`Progress` (or None) instead of calling tqdm itself, so callers choose.

    progress = Progress(quiet=args.quiet)
    with progress("render", total=len(frames), unit="frame") as bar:
        for f in frames:
            ...
            bar.update()
    for batch in progress("epoch 1/10", iterable=batches):  # or wrap a loop
        ...
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import IO, Any


@dataclass(frozen=True)
class Progress:
    """Factory of tqdm bars; every bar is disabled when `quiet` or the stream is not a terminal."""

    quiet: bool = False
    stream: IO[str] | None = None  # default: sys.stderr at the time a bar is made

    @property
    def enabled(self) -> bool:
        stream = self.stream or sys.stderr
        return not self.quiet and bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, desc: str, total: int | float | None = None, unit: str = "it", iterable: Any = None, **kw: Any):
        """A tqdm bar (use as a context manager, call ``update``), or one wrapping `iterable` to loop over."""
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, file=self.stream or sys.stderr,
                    disable=not self.enabled, dynamic_ncols=True, leave=False, **kw)


QUIET = Progress(quiet=True)
"""Never shows anything (the default of library functions that take a ``progress``)."""
