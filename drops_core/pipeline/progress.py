"""Progress of a long loop written to the log, for runs nobody watches on a terminal (batch jobs, nohup, CI).

``StageContext.progress`` returns a tqdm bar when the run is interactive and a :class:`LogProgress` otherwise.
``LogProgress`` has the part of tqdm's interface the stages use: iteration over an iterable, ``update(n)``,
``set_postfix(dict, **kw)``, ``close()``, use as a context manager, the ``n`` / ``total`` / ``desc`` attributes and
tqdm's ``initial=`` (a resumed loop). Each time another ~5 % of ``total`` is done (``steps`` lines in all), and at
``close()`` when the loop stopped between two such points, it writes one INFO line to the ``drops`` logger::

    [dmp_fit] 250/5000 (5%) total=0.0123, l1=0.01 | 0.213 s/it, ETA 16m52s

The last line of a finished loop says ``took 17m45s`` instead of the ETA. A 5 % line comes at most every
``min_interval_s`` seconds (default 10), so a loop of a few seconds writes its last line only.
With no known total (``total=None`` and
an iterable without ``len``) it writes a line every ``every_s`` seconds (default 60) instead, with the elapsed time
and no percentage or ETA, and a last one at ``close()``. Other tqdm keywords are ignored.
"""

from __future__ import annotations

import logging
import time


def format_duration(seconds: float) -> str:
    """``42s``, ``3m05s``, ``2h07m``."""
    s = int(round(max(seconds, 0.0)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def progress_label(stage: str, desc: str | None) -> str:
    """What a log line starts with: ``stage/desc``, or ``desc`` alone when it already starts with the stage name."""
    if not desc:
        return stage
    return desc if desc.startswith(stage) else f"{stage}/{desc}"


def _fmt_value(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


class LogProgress:
    """A tqdm stand-in that logs (see the module docstring). ``clock``: seconds, monotonic (tests pass a fake)."""

    def __init__(
        self,
        iterable=None,
        total=None,
        desc: str | None = None,
        log: logging.Logger | None = None,
        initial: int = 0,
        steps: int = 20,
        every_s: float = 60.0,
        min_interval_s: float = 10.0,
        clock=time.monotonic,
        **_tqdm_kw,
    ):
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.iterable, self.total, self.desc = iterable, total, desc or "progress"
        self.log = log or logging.getLogger("drops")
        self.n = self._n0 = self._n_logged = initial
        self.postfix: dict = {}
        self._steps, self._every_s, self._clock = max(int(steps), 1), float(every_s), clock
        self._min_interval_s = float(min_interval_s)
        self._t0 = self._t_logged = clock()
        self._closed = False

    def __iter__(self):
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def update(self, n: int = 1):
        self.n += n
        if self._due():
            self._emit()

    def set_postfix(self, ordered_dict=None, refresh=True, **kwargs):
        """Replace the values shown after the count (tqdm semantics: a dict and/or keywords)."""
        self.postfix = {**(ordered_dict or {}), **kwargs}

    def close(self):
        if not self._closed and self.n != self._n_logged:
            self._emit()
        self._closed = True

    def _due(self) -> bool:
        since = self._clock() - self._t_logged
        if self.total:
            return self._step_of(self.n) > self._step_of(self._n_logged) and since >= self._min_interval_s
        return since >= self._every_s

    def _step_of(self, n) -> int:
        return int(n * self._steps // self.total)

    def _emit(self):
        now = self._clock()
        self.log.info("[%s] %s", self.desc, self.message(now))
        self._n_logged, self._t_logged = self.n, now

    def message(self, now: float) -> str:
        """``i/total (p%) postfix | s/it, ETA`` at clock time ``now`` (``took ...`` instead of the ETA once done)."""
        parts = [f"{self.n}/{self.total} ({100.0 * self.n / self.total:.0f}%)" if self.total else f"{self.n}"]
        if self.postfix:
            parts.append(", ".join(f"{k}={_fmt_value(v)}" for k, v in self.postfix.items()))
        timing = self._timing(now)
        return " ".join(parts) + (" | " + ", ".join(timing) if timing else "")

    def _timing(self, now: float) -> list[str]:
        done, elapsed = self.n - self._n0, now - self._t0
        if done <= 0:
            return []
        rate = elapsed / done
        if not self.total:
            return [f"{rate:.3g} s/it", f"elapsed {format_duration(elapsed)}"]
        if self.n >= self.total:
            return [f"{rate:.3g} s/it", f"took {format_duration(elapsed)}"]
        return [f"{rate:.3g} s/it", f"ETA {format_duration(rate * (self.total - self.n))}"]
