"""node_util: Throttled, one log line per cause per interval, the repeats held back counted on the next line (a
flood over DDS: tests/ros/test_foxglove.py); a stop signal in a finaliser prints no traceback; a burst of SIGINTs
stops a node once, with no traceback and exit status 0."""
from probemde_nodes.node_util import Throttled


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_one_line_per_cause_per_interval_with_the_count_of_repeats():
    lines: list[str] = []
    clock = Clock()
    warn = Throttled(lines.append, interval_s=5.0, clock=clock)
    assert warn("ignoring image: 130x128 does not match camera info 128x128")
    for k in range(37):                   # the same problem with other values, within the interval: held back
        clock.t += 0.1
        assert not warn(f"ignoring image: {k}x{k + 1} does not match camera info 128x128")
    assert warn("ignoring image: encoding '32FC1' is not one of 'rgb8', 'bgr8'")    # another problem: its own line
    assert not warn("ignoring image: encoding 'mono8' is not one of 'rgb8', 'bgr8'")
    clock.t = 105.0
    assert warn("ignoring image: 64x64 does not match camera info 128x128")
    assert lines == ["ignoring image: 130x128 does not match camera info 128x128",
                     "ignoring image: encoding '32FC1' is not one of 'rgb8', 'bgr8'",
                     "ignoring image: 64x64 does not match camera info 128x128 (37 more in 5 s)"]
    clock.t = 200.0                       # a quiet cause logs at once, with no count
    assert warn("ignoring image: 1x1 does not match camera info 128x128")
    assert lines[-1] == "ignoring image: 1x1 does not match camera info 128x128"


def test_a_named_cause_groups_lines_of_any_text():
    lines: list[str] = []
    warn = Throttled(lines.append, clock=Clock())
    assert warn("first", cause="peer")
    assert not warn("a different text", cause="peer")
    assert lines == ["first"]


def test_the_causes_remembered_are_bounded():
    lines: list[str] = []
    warn = Throttled(lines.append, clock=Clock())
    names = [f"field_{chr(97 + k // 26)}{chr(97 + k % 26)}" for k in range(Throttled.MAX_CAUSES + 50)]
    for name in names:                    # distinct problems (no number or quote in them to mask)
        warn(f"ignoring status: {name} is missing")
    assert len(warn.causes) == Throttled.MAX_CAUSES and len(lines) == len(names)
    assert not warn(f"ignoring status: {names[-1]} is missing")          # the newest is still throttled
    assert warn(f"ignoring status: {names[0]} is missing")               # the oldest was forgotten


class _RaisesInFinaliser:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def __del__(self) -> None:
        raise self.exc


def test_an_interrupt_in_a_finaliser_during_a_stop_prints_no_traceback_but_other_errors_still_do(capsys,
                                                                                                monkeypatch):
    import sys

    from probemde_nodes.node_util import _drop_interrupts_in_finalisers
    monkeypatch.setattr(sys, "unraisablehook", _drop_interrupts_in_finalisers)
    obj = _RaisesInFinaliser(KeyboardInterrupt())       # a SIGINT landing in rclpy's Future.__del__, say
    del obj
    assert capsys.readouterr().err == ""
    obj = _RaisesInFinaliser(OSError("Signal 2 ignored due to race condition"))   # one just as SIG_IGN came in
    del obj
    assert capsys.readouterr().err == ""
    obj = _RaisesInFinaliser(ValueError("a real bug in a finaliser"))
    del obj
    err = capsys.readouterr().err
    assert "Traceback" in err and "a real bug in a finaliser" in err


SLOW_STOP_NODE = """
import sys, time
from rclpy.node import Node
from probemde_nodes.node_util import run_node

class SlowStop(Node):
    def __init__(self):
        super().__init__("slow_stop")
        self.create_timer(0.001, lambda: sum(range(200)))    # Python bytecode running when the signals land
        print("up", flush=True)

    def destroy_node(self):
        time.sleep(1.0)                                       # a long stop, as a recorder finalising its bag
        print("destroyed", flush=True)
        return super().destroy_node()

sys.exit(run_node(SlowStop))
"""


def test_a_burst_of_sigints_stops_a_node_once_without_a_traceback(tmp_path):
    """rclpy stops the spin; Python raises no KeyboardInterrupt anywhere (not in a callback, a finaliser or the
    slow stop), however many SIGINTs come (the parent-death signal, a user's repeated Ctrl-C)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "slow_stop.py"
    script.write_text(SLOW_STOP_NODE)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout.readline().strip() == "up"
        for _ in range(8):                                    # during the spin and then during the slow stop
            proc.send_signal(signal.SIGINT)
            time.sleep(0.15)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "destroyed" in out and "Traceback" not in err and "KeyboardInterrupt" not in err, err
