"""Progress of long work: a bar on a terminal, a line every few seconds otherwise.

One :class:`Progress` per piece of long work (a path, a study, a sweep, a benchmark). Where
its stream (stderr) is a terminal it redraws one status line in place; anywhere else -- a
pipe, a log file, a CI job -- it logs a line through the ``fem_torus.progress`` logger every
:data:`INTERVAL_S` seconds (also while one long item runs: a thread keeps the time) and one
when the work ends. Each line says what is done (states or
runs), the latest ``P`` and ``rho(0)`` where there are any, the rate and, where it can be
estimated, the time left::

    solve paper-free-C0.3: 31 states, P = 2.41, rho0 = 2.106, 2.0 s, ~1.1 s left, 15.2 states/s

Whether anything is shown is the ``fem_torus.progress`` logger's business: the command line
gives it its own handler on stderr (``-q`` raises its level to silence it); a library user who
configures logging at INFO sees the lines, anyone else sees nothing.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time

log = logging.getLogger("fem_torus.progress")

__all__ = ["Progress", "INTERVAL_S", "path_fraction", "StderrHandler", "clear_bar", "BarAwareStream"]

#: seconds between two progress lines when the stream is not a terminal
INTERVAL_S = 5.0
_REDRAW_S = 0.1  # at most ten redraws of a terminal bar a second
_BAR = 16  # characters of the bar

_active: Progress | None = None  # the bar on the terminal, cleared before a log record


def _number(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, s = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes} min {s:02d} s"
    return f"{minutes // 60} h {minutes % 60:02d} min"


def path_fraction(scene):
    """How far along its path a state is, from the scene's ends (``path.P_max``, ``rho0_max``,
    ``V_max``, ``m_max``).

    Returns a function of the state's ``P``, ``rho0``, ``V`` and ``m`` giving a fraction in
    [0, 1] (the largest of the ratios of the way from the undeformed value to the end): an
    estimate -- a path that stops at its wrinkling onset ends before any.
    """
    from .scene import undeformed_volume

    path = scene.path
    starts = {"P": 0.0, "rho0": 1.0 + scene.torus.r, "V": undeformed_volume(scene.torus.r), "m": 1.0}
    ends = {"P": path.P_max, "rho0": path.rho0_max, "V": path.V_max, "m": path.m_max}

    def fraction(**values):
        parts = [0.0]
        for name, end in ends.items():
            value, start = values.get(name), starts[name]
            if end is not None and value is not None and end > start:
                parts.append((float(value) - start) / (end - start))
        return min(1.0, max(parts))

    # the status line shows V where the scene controls or asks for it
    fraction.volume = (scene.load.control != "pressure" or path.V_max is not None
                       or bool(scene.output.at_V))
    return fraction


class Progress:
    """Reports the progress of one piece of work (see the module notes).

    Parameters
    ----------
    label : str
        What is running (``"solve paper-free-C0.3"``).
    total : int, optional
        How many items the work has, when known (runs of a study): the time left follows.
    unit : str
        What an item is (``"states"``, ``"runs"``, ``"points"``).
    fraction : callable, optional
        ``fraction(**values)`` -> the share of the work done (e.g. :func:`path_fraction`), for
        a time left when the number of items is not known.
    stream : file, optional
        Where a terminal bar goes (default ``sys.stderr``).
    t0 : float, optional
        When the work began (``time.perf_counter()``; default: now).
    """

    def __init__(
        self,
        label: str,
        *,
        total: int | None = None,
        unit: str = "states",
        fraction=None,
        stream=None,
        t0: float | None = None,
    ):
        self.label, self.total, self.unit, self.fraction = label, total, unit, fraction
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = log.isEnabledFor(logging.INFO)
        try:
            self.tty = self.enabled and self.stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.done = 0
        self.values: dict = {}
        self.t0 = time.perf_counter() if t0 is None else t0  # when the work began
        self._last_line = self.t0
        self._last_draw = 0.0
        self._drawn = 0
        self._closed = False
        self._stop = threading.Event()
        self._ticker = None
        if self.enabled:  # lines (or a redrawn bar) also while nothing is reported: a long run
            self._ticker = threading.Thread(target=self._tick, name="progress", daemon=True)
            self._ticker.start()

    def _tick(self) -> None:
        while not self._stop.wait(max(INTERVAL_S, 1.0) if not self.tty else 1.0):
            now = time.perf_counter()
            if self.tty:
                self._draw(now)
            elif now - self._last_line >= INTERVAL_S:
                self._last_line = now
                log.info("%s", self.line(now))

    # -- reporting ----------------------------------------------------------------------------
    def update(self, n: int = 1, **values) -> None:
        """``n`` more items done; ``values`` (``P=``, ``rho0=``, any text) describe the latest."""
        self.done += n
        self.values.update({k: v for k, v in values.items() if v is not None})
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            if now - self._last_draw >= _REDRAW_S:
                self._draw(now)
        elif now - self._last_line >= INTERVAL_S:
            self._last_line = now
            log.info("%s", self.line(now))

    def state(self, state) -> None:
        """One more converged state of a path (its ``P`` and ``rho0`` shown)."""
        row = state.row()
        extra = {}
        if row.get("m") is not None:  # gas control
            extra["m"] = float(row["m"])
        if row.get("m") is not None or getattr(self.fraction, "volume", False):
            extra["V"] = float(row["volume"])
        self.update(P=float(row["P"]), rho0=float(row["rho0"]), **extra)

    def close(self, note: str = "") -> None:
        """The work ended: the bar is replaced by (or the log gets) the final line."""
        if self._closed:
            return
        self._closed = True
        self._halt()
        if not self.enabled:
            return
        now = time.perf_counter()
        text = self.line(now, final=True) + (f" ({note})" if note else "")
        if self.tty:
            self._erase()
            global _active
            if _active is self:
                _active = None
        log.info("%s", text)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is not None and not self.done:  # nothing done: the error speaks alone
            self._closed = True
            self._halt()
            if self.tty:
                self._erase()
            return False
        self.close(
            "interrupted" if exc_type is KeyboardInterrupt else "failed" if exc_type is not None else ""
        )
        return False

    def _halt(self) -> None:
        self._stop.set()
        if self._ticker is not None and self._ticker is not threading.current_thread():
            self._ticker.join()

    # -- text ------------------------------------------------------------------------------------
    def _left(self, elapsed: float) -> float | None:
        if self.total:
            if not self.done or self.done >= self.total:
                return None
            return elapsed * (self.total - self.done) / self.done
        f = self._fraction()
        if f is not None and 0.02 <= f < 1.0 and elapsed > 0:
            return elapsed * (1.0 - f) / f
        return None

    def _fraction(self) -> float | None:
        """The share of the work done in [0, 1]; None when unknown (a NaN or infinite value,
        e.g. from a state's NaN, gives no bar and no time left rather than an error)."""
        if self.total:
            f = self.done / self.total
        elif self.fraction is not None:
            try:
                f = float(self.fraction(**self.values))
            except (TypeError, ValueError, ArithmeticError):
                return None
        else:
            return None
        return min(1.0, max(0.0, f)) if math.isfinite(f) else None

    def line(self, now: float | None = None, final: bool = False) -> str:
        """The status line: items done, latest values, rate, elapsed and (not final) time left."""
        now = time.perf_counter() if now is None else now
        elapsed = now - self.t0
        count = f"{self.done}/{self.total}" if self.total else f"{self.done}"
        parts = [f"{count} {self.unit}"]
        parts += [f"{k} = {_number(v)}" for k, v in self.values.items()]
        parts.append(_duration(elapsed))
        left = None if final else self._left(elapsed)
        if left is not None and math.isfinite(left):
            parts.append(f"~{_duration(left)} left")
        if elapsed >= 0.05 and self.done:  # a rate over less is noise
            parts.append(f"{self.done / elapsed:.3g} {self.unit}/s")
        return f"{self.label}: " + ", ".join(parts)

    def _draw(self, now: float) -> None:
        global _active
        _active = self
        self._last_draw = now
        f = self._fraction()
        bar = ""
        if f is not None:
            full = int(round(f * _BAR))
            bar = "[" + "#" * full + "-" * (_BAR - full) + "] "
        text = bar + self.line(now)
        width = _columns() - 1
        text = text[:width]
        pad = max(0, self._drawn - len(text))
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        self._drawn = len(text)

    def _erase(self) -> None:
        if self._drawn:
            self.stream.write("\r" + " " * self._drawn + "\r")
            self.stream.flush()
            self._drawn = 0


def _columns() -> int:
    import shutil

    return shutil.get_terminal_size((100, 24)).columns


def clear_bar() -> None:
    """Erase the terminal bar (it is drawn again at its next update): before other output."""
    if _active is not None:
        _active._erase()


class StderrHandler(logging.StreamHandler):
    """A handler on the current ``sys.stderr`` that erases a terminal bar before each record."""

    def __init__(self):
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # logging.StreamHandler sets it; the current stderr is used
        pass

    def emit(self, record):
        clear_bar()
        super().emit(record)


class BarAwareStream:
    """A text stream (stdout on the terminal of the bar) that erases the bar before it writes.

    A table printed row by row while a bar runs (``study stability``, ``bench``) then keeps its
    rows whole; the bar is drawn again below them.
    """

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        clear_bar()
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)
