"""The simulated deployment's worker processes never outlive the process that started
them, even when that process is killed without a chance to stop them."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purposes
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_workers_stop_when_their_stack_is_killed(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from ols_app.commands.simstack import SimStack
        stack = SimStack({str(ROOT / "resources" / "scenarios" / "default.toml")!r}, scale=0.25, fps=4.0,
                         stations=["O", "T1"])
        stack.start(wait_up_s=90.0)
        print(" ".join(str(p.pid) for p in stack.procs.values()), flush=True)
        time.sleep(600)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = parent.stdout.readline()
        pids = [int(x) for x in line.split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids), line
    finally:
        parent.send_signal(signal.SIGKILL)  # no teardown: only the workers' own watch can stop them
        parent.wait(10)
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.2)
    left = [p for p in pids if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"worker processes {left} outlived the killed stack"
