"""Progress bars and logging setup."""

from __future__ import annotations

import io
import logging

import pytest

from rcrid import logsetup, progress


class _TTY(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(autouse=True)
def _reset(monkeypatch):
    monkeypatch.delenv("RCRID_PROGRESS", raising=False)
    progress.set_quiet(False)
    yield
    progress.set_quiet(False)


def test_bar_shown_on_a_terminal_only():
    tty, pipe = _TTY(), io.StringIO()
    assert list(progress.progress(range(3), desc="work", file=tty)) == [0, 1, 2]
    assert "work" in tty.getvalue()
    assert list(progress.progress(range(3), desc="work", file=pipe)) == [0, 1, 2]
    assert pipe.getvalue() == ""


def test_quiet_and_environment_override(monkeypatch):
    tty = _TTY()
    progress.set_quiet(True)
    assert progress.is_quiet() and not progress.enabled(tty)
    assert list(progress.progress("ab", file=tty)) == ["a", "b"] and tty.getvalue() == ""
    monkeypatch.setenv("RCRID_PROGRESS", "1")
    assert progress.enabled(io.StringIO())  # forced on, even quiet and not a terminal
    monkeypatch.setenv("RCRID_PROGRESS", "0")
    progress.set_quiet(False)
    assert not progress.enabled(_TTY())


def test_manual_bar_counts():
    with progress.progress(total=5, desc="steps", file=_TTY()) as bar:
        bar.update(2)
        bar.update(3)
        assert bar.n == 5


def test_setup_logging_is_idempotent_and_levels(tmp_path):
    root = logging.getLogger()
    before = list(root.handlers)
    stream = io.StringIO()
    try:
        logsetup.setup_logging(stream=stream)
        h = logsetup.setup_logging(quiet=True, stream=stream)
        console = [x for x in root.handlers if getattr(x, "_rcrid_console", False)]
        assert console == [h] and h.level == logging.WARNING
        logging.getLogger("rcrid.x").info("hidden when quiet")
        logging.getLogger("rcrid.x").warning("shown when quiet")
        assert "shown when quiet" in stream.getvalue()
        assert "hidden when quiet" not in stream.getvalue()
        fh = logsetup.attach_file(tmp_path / "log.txt")
        logging.getLogger("rcrid.x").debug("debug reaches the file")
        logsetup.detach_file(fh)
        assert "debug reaches the file" in (tmp_path / "log.txt").read_text()
        assert "debug reaches the file" not in stream.getvalue()
    finally:
        for x in list(root.handlers):
            if x not in before:
                root.removeHandler(x)


def test_console_handler_follows_sys_stderr(monkeypatch):
    root = logging.getLogger()
    before = list(root.handlers)
    try:
        first = io.StringIO()
        monkeypatch.setattr("sys.stderr", first)
        logsetup.setup_logging()
        first.close()  # e.g. a test's captured stream, gone after the test
        second = io.StringIO()
        monkeypatch.setattr("sys.stderr", second)
        logging.getLogger("rcrid.x").warning("after the swap")
        assert "after the swap" in second.getvalue()
    finally:
        for x in list(root.handlers):
            if x not in before:
                root.removeHandler(x)
