"""A killed sweep, end to end (issue 27): SIGKILL at random moments of a one-process ``pgjax sweep``
and of either process of a two-process one; rerunning the same command(s) completes the sweep and
its ``sweep.csv`` (less wall time) and every metrics row equal an uninterrupted sweep's. The
surviving process of the two stops in one line with exit 75 (or finishes, when the kill came after
its last wait) instead of waiting for its dead peer. The kill moments are drawn from a seeded
generator over the reference's wall time and printed on failure. Long: about 3 minutes with a
warm cache; the waits themselves are tested cheaply in tests/test_peers.py."""
import signal
import subprocess
import time

import numpy as np
import pytest
from test_sweep import SUB, _compare, _env

WAIT_S = 20   # the rendezvous timeout: a process killed before it joined is waited for this long
SUB8 = [a if a != "4" else "8" for a in SUB] + ["--checkpoint-every", "1"]   # 8 iterations, 4 chunks


def _start(out, extra=()):
    return subprocess.Popen(SUB8 + ["--out", out, *extra], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _two(out):
    return [_start(out, ["--num-processes", "2", "--process-id", str(i), "--rendezvous-timeout", str(WAIT_S)])
            for i in range(2)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("ref") / "sweep")
    t0 = time.monotonic()
    p = _start(out)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    return out, time.monotonic() - t0


@pytest.mark.long
def test_a_one_process_sweep_killed_at_random_moments_then_rerun_equals_an_uninterrupted_one(reference, tmp_path):
    ref, wall = reference
    for k, t in enumerate(np.random.default_rng(27).uniform(0.3, 1.0, size=3) * wall):
        out = str(tmp_path / f"k{k}")
        p = _start(out)
        time.sleep(t)
        p.send_signal(signal.SIGKILL)
        p.communicate()
        r = _start(out)
        _, err = r.communicate(timeout=600)
        assert r.returncode == 0, (t, err[-3000:])
        assert "Traceback" not in err, (t, err[-3000:])
        _compare(ref, out, rows=6 * 8)


@pytest.mark.long
@pytest.mark.parametrize("victim", [1, 0])
def test_a_two_process_sweep_with_one_process_killed_stops_the_other_in_one_line_and_reruns_to_the_same_sweep(
        reference, tmp_path, victim):
    ref, wall = reference
    t = np.random.default_rng(victim).uniform(0.4, 0.9) * wall
    out = str(tmp_path / "two")
    procs = _two(out)
    time.sleep(t)
    procs[victim].send_signal(signal.SIGKILL)
    killed = time.monotonic()
    _, err = procs[1 - victim].communicate(timeout=600)
    survivor_s = time.monotonic() - killed
    lines = [ln for ln in err.splitlines() if ln.startswith("pgjax")]
    code = procs[1 - victim].returncode
    procs[victim].communicate()
    assert code in (0, 75), (t, code, err[-3000:])
    assert "Traceback" not in err, (t, err[-3000:])
    if code == 75:   # killed after it joined: named at once; before: the rendezvous's stated timeout
        assert len(lines) == 1, (t, lines)
        assert (f"process {victim} (pid {procs[victim].pid} on " in lines[0]
                and "rerun the same command on every process" in lines[0]) or \
            f"process(es) {victim} did not start within {WAIT_S} s" in lines[0], (t, lines)
    assert survivor_s < wall + WAIT_S + 30, (t, survivor_s)      # its own share at most, then the wait ends
    again = _two(out)
    outs = [p.communicate(timeout=600) for p in again]
    assert [p.returncode for p in again] == [0, 0], (t, [o[1][-2000:] for o in outs])
    _compare(ref, out, rows=6 * 8)
