"""Progress bars: shown on a terminal, silent in pipes/logs and with quiet."""

from __future__ import annotations

import io

from echo_model.progress import QUIET, Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run(progress: Progress) -> None:
    with progress("rendering demo.gif", total=5, unit="frame", ncols=80, mininterval=0) as bar:
        for _ in range(5):
            bar.update()
    for _ in progress("copying", total=3, iterable=range(3), ncols=80, mininterval=0):
        pass


def test_a_terminal_gets_bars():
    out = _Terminal()
    p = Progress(stream=out)
    assert p.enabled
    _run(p)
    text = out.getvalue()
    assert "rendering demo.gif" in text and "5/5" in text and "copying" in text


def test_quiet_and_pipes_get_nothing():
    for p in (Progress(quiet=True, stream=_Terminal()), Progress(stream=io.StringIO()), QUIET):
        assert not p.enabled
        stream = p.stream or io.StringIO()
        _run(p)
        assert stream.getvalue() == ""
