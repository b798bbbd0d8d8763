"""ctx.progress: a tqdm bar on a terminal; otherwise LogProgress, which logs one INFO line per ~5 % (postfix values,
s/it, ETA) through the `drops` logger. Timings come from a fake clock: nothing here depends on wall-clock time."""

from __future__ import annotations

import logging

import pytest

from drops_core.pipeline.context import StageContext
from drops_core.pipeline.progress import LogProgress, format_duration, progress_label


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _ctx(tmp_path, show_progress=False):
    return StageContext(
        stage="fit",
        scene=None,
        params={},
        out=tmp_path,
        outputs_dir=tmp_path,
        device="cpu",
        inputs={},
        show_progress=show_progress,
    )


def _lines(caplog):
    return [r.getMessage() for r in caplog.records if r.name == "drops" and r.levelno == logging.INFO]


def test_updates_log_about_every_5_percent(tmp_path, caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="drops"):
        bar = _ctx(tmp_path).progress(total=100, desc="fit", clock=clock)
        assert isinstance(bar, LogProgress)
        for i in range(100):
            clock.t += 10.0
            bar.update(1)
            bar.set_postfix({"total": f"{0.5 / (i + 1):.3g}", "l1": 0.25})
        bar.close()
    lines = _lines(caplog)
    assert 19 <= len(lines) <= 21
    assert all(ln.startswith("[fit] ") and "s/it" in ln for ln in lines)
    assert all("ETA" in ln for ln in lines[:-1]) and "took" in lines[-1]
    assert "10/100 (10%)" in lines[1] and "total=0.05" in lines[1] and "l1=0.25" in lines[1]
    assert "100/100 (100%)" in lines[-1] and "total=0.005" in lines[-1]


def test_iteration_yields_every_item_and_logs_at_the_end(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="drops"):
        items = list(_ctx(tmp_path).progress([f"v{i}" for i in range(7)], desc="masks prescan", min_interval_s=0))
    assert items == [f"v{i}" for i in range(7)]
    lines = _lines(caplog)
    assert len(lines) == 7  # fewer items than 5 % steps: one line per item
    assert lines[-1].startswith("[fit/masks prescan] 7/7 (100%)")


def test_a_short_loop_writes_only_its_last_line(caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="drops"):
        with LogProgress(total=120, desc="evaluate", clock=clock) as bar:
            for _ in range(120):
                clock.t += 0.02  # 2.4 s in all: under min_interval_s
                bar.update(1)
    lines = _lines(caplog)
    assert len(lines) == 1 and lines[0].startswith("[evaluate] 120/120 (100%)") and "took 2s" in lines[0]


def test_eta_and_rate_from_the_clock(caplog):
    clock = FakeClock()
    bar = LogProgress(total=100, desc="dmp_fit", clock=clock)
    for _ in range(50):
        clock.t += 2.0
        bar.update()
    assert bar.message(clock.t) == "50/100 (50%) | 2 s/it, ETA 1m40s"
    bar.set_postfix(loss="0.0123", n=400)
    assert bar.message(clock.t) == "50/100 (50%) loss=0.0123, n=400 | 2 s/it, ETA 1m40s"


def test_resumed_loop_counts_from_initial(caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="drops"):
        with LogProgress(total=100, initial=50, desc="dmp_fit", clock=clock, min_interval_s=1.0) as bar:
            for _ in range(50):
                clock.t += 1.0
                bar.update(1)
    lines = _lines(caplog)
    assert len(lines) == 10 and "55/100 (55%)" in lines[0]
    assert "1 s/it" in lines[0] and "ETA 45s" in lines[0]  # rate over this run's iterations only


def test_early_stop_logs_where_it_stopped(caplog):
    with caplog.at_level(logging.INFO, logger="drops"):
        with LogProgress(total=100, desc="x", min_interval_s=0) as bar:
            for _ in range(42):
                bar.update()
    lines = _lines(caplog)
    assert len(lines) == 9 and "42/100 (42%)" in lines[-1]


def test_unknown_total_logs_by_time(caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="drops"):
        bar = LogProgress(iter(range(10)), desc="x", every_s=10.0, clock=clock)
        for _ in bar:
            clock.t += 3.0
    lines = _lines(caplog)
    assert lines == [
        "[x] 4 | 3 s/it, elapsed 12s",
        "[x] 8 | 3 s/it, elapsed 24s",  # >= 10 s apart
        "[x] 10 | 3 s/it, elapsed 30s",
    ]  # the end


def test_interactive_context_gives_a_tqdm_bar(tmp_path, caplog):
    from tqdm.auto import tqdm

    with caplog.at_level(logging.INFO, logger="drops"):
        bar = _ctx(tmp_path, show_progress=True).progress(range(3), desc="fit")
        assert isinstance(bar, tqdm)
        assert list(bar) == [0, 1, 2]
    assert _lines(caplog) == []


def test_label_names_stage_and_loop():
    assert progress_label("export", "orbit") == "export/orbit"
    assert progress_label("evaluate", "evaluate (static)") == "evaluate (static)"
    assert progress_label("depth", None) == "depth"


@pytest.mark.parametrize("s, text", [(0.4, "0s"), (42, "42s"), (185, "3m05s"), (7620, "2h07m")])
def test_format_duration(s, text):
    assert format_duration(s) == text
