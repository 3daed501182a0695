"""A first run says why it is slow: the kernels compiling, a progress line and the time it took; a run
that loads them from the cache says nothing."""

import io

import numba
import pytest

from pacnav_onboard.core import compiled
from sim_bridge.kernels import CompileNotice


def test_the_listener_reports_a_project_kernel_compiling_and_nothing_once_compiled(monkeypatch):
    def double(x):
        return 2.0 * x

    fresh = numba.njit(cache=False)(double)
    monkeypatch.setattr(compiled, "KERNELS", [fresh])
    seen = []
    with compiled.compiling(seen.append):
        assert fresh(2.0) == 4.0
        assert fresh(3.0) == 6.0       # same argument types: compiled already
        assert numba.njit(cache=False)(lambda x: x + 1)(1) == 2   # not a project kernel: not reported
    assert seen == ["test_the_listener_reports_a_project_kernel_compiling_and_nothing_once_compiled.<locals>.double"]
    assert fresh(2) == 4               # outside: a new compilation is not reported
    assert len(seen) == 1


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_the_notice_says_what_is_compiling_every_few_seconds_and_how_long_it_took(monkeypatch):
    monkeypatch.setattr(compiled, "KERNELS", [object()] * 7)
    stream, clock = io.StringIO(), FakeClock()
    notice = CompileNotice(stream, clock, every_s=5.0)
    monkeypatch.setattr("sim_bridge.kernels.KERNELS", compiled.KERNELS)
    for t, name in ((10.0, "a"), (11.0, "b"), (16.0, "c"), (17.0, "d")):
        clock.t = t
        notice(name)
    clock.t = 17.5
    notice.finish()
    assert stream.getvalue().splitlines() == [
        "compiling the numba kernels for this machine and this version of the code (20-40 s on 2 cores, once; "
        "later runs load them from the cache)",
        "  1 of 7 kernels compiled, 0 s: a",
        "  3 of 7 kernels compiled, 6 s: c",
        "4 kernels compiled in 7.5 s; cached for the next runs",
    ]


def test_nothing_compiled_nothing_said():
    stream = io.StringIO()
    CompileNotice(stream, FakeClock()).finish()
    assert stream.getvalue() == ""


def test_the_demo_help_says_a_first_run_compiles(capsys):
    from sim_bridge import demo

    with pytest.raises(SystemExit):
        demo.main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "the first run on a machine compiles the kernels first (20-40 s on 2 cores)" in out


def test_the_service_logs_once_why_its_first_start_is_slow(caplog):
    from pacnav_onboard.service.service import _announce_compiling

    on_compile = _announce_compiling()
    with caplog.at_level("INFO", logger="pacnav.service"):
        on_compile("select")
        on_compile("gate")
    assert [r.getMessage() for r in caplog.records] == [
        "compiling the pipeline's kernels: the first start after an install or an upgrade (about 25 s on 2 cores, "
        "minutes on a small board); later starts load them from the cache"]
