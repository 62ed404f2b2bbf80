import io

import pytest

from jaxsph.progress import ProgressBar


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class TTY(io.StringIO):
    def isatty(self):
        return True


def test_eta_from_fake_clock():
    clock, out = FakeClock(), TTY()
    bar = ProgressBar(200, label="run", stream=out, clock=clock, width=10)
    bar.update(0)
    assert "ETA --" in out.getvalue()
    clock.now += 10.0
    bar.update(100, t=0.45, dt=1e-3)
    line = out.getvalue().split("\r")[-1]
    assert line.startswith("run [#####.....]  50% 100/200 steps  t=0.45  ETA 10 s  dt=0.001")
    clock.now += 140.0  # 150 s for 75 % -> 50 s left
    bar.update(150)
    assert "ETA 50 s" in out.getvalue().split("\r")[-1]
    clock.now += 50.0
    bar.update(200)
    assert "ETA 0 s" in out.getvalue().split("\r")[-1]
    bar.close()
    assert out.getvalue().endswith("\nrun done in 3 min 20 s\n")
    assert "\n" not in out.getvalue()[: -len("\nrun done in 3 min 20 s\n")]


def test_tty_redraw_clears_longer_previous_line():
    out = TTY()
    bar = ProgressBar(10, stream=out, clock=FakeClock())
    bar.update(1, residual=123456.0, iterations=40)
    bar.update(2)
    first, second = out.getvalue().split("\r")[1:]
    assert len(second) == len(first)
    assert second.rstrip(" ").endswith("ETA 0 s")


def test_non_tty_output_has_bounded_line_count():
    clock, out = FakeClock(), io.StringIO()
    total = 1000
    bar = ProgressBar(total, stream=out, clock=clock)
    for done in range(total + 1):
        clock.now += 0.01
        bar.update(done, t=done * 1e-3)
    bar.close()
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 12  # 0 %, 10 %, ..., 100 % and the closing line
    assert " 100% 1000/1000 steps" in lines[-2]
    assert lines[-1] == "done in 10 s"


def test_disabled_bar_writes_nothing():
    out = TTY()
    bar = ProgressBar(10, stream=out, enabled=False)
    for done in range(11):
        bar.update(done, t=0.1)
    bar.close()
    assert out.getvalue() == ""


def test_defaults_to_stderr_and_context_manager_closes(capsys):
    with ProgressBar(4, label="sim") as bar:
        bar.update(4)
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "sim [" in captured.err and "4/4 steps" in captured.err
    assert captured.err.endswith("sim done in 0 s\n")


@pytest.mark.parametrize(
    ("seconds", "text"), [(59.4, "ETA 59 s"), (125.0, "ETA 2 min 05 s"), (7260.0, "ETA 2 h 01 min")]
)
def test_eta_formatting(seconds, text):
    clock, out = FakeClock(), io.StringIO()
    bar = ProgressBar(2, stream=out, clock=clock)
    clock.now += seconds
    bar.update(1)
    assert text in out.getvalue()
