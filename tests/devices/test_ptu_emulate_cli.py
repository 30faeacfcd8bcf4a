"""`ols emulate ptu` started as its own process, used by the real driver, stopped by Ctrl-C."""
import math
import signal
import subprocess
import sys

import pytest

from ols_app.devices.ptu import PtuD46
from ols_app.devices.ptu.profiles import D46_17, D46_70

# The command module is driven through a fresh parser, as the CLI does with every module.
LAUNCH = (
    "import argparse, sys\n"
    "from ols_app.commands import emulate\n"
    "p = argparse.ArgumentParser(prog='ols'); s = p.add_subparsers(dest='command')\n"
    "emulate.register(s)\n"
    "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))\n"
)


def start(*args):
    return subprocess.Popen([sys.executable, "-c", LAUNCH, "emulate", "ptu", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stops_on_ctrl_c(proc) -> None:
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "emulator stopped" in out


@pytest.mark.parametrize("where, profile", [(["--port", "0"], D46_70), (["--pty"], D46_17)])
def test_emulate_prints_where_it_listens_and_stops_on_ctrl_c(where, profile):
    proc = start("--profile", profile.name.lower(), *where)
    try:
        first = proc.stdout.readline()
        uri = proc.stdout.readline().split("connect with: ")[1].strip()
        assert profile.name in first and "listening on" in first
        assert uri.startswith("serial:///dev/" if "--pty" in where else "socket://127.0.0.1:")
        with PtuD46(uri, poll_hz=0) as ptu:
            res = profile.pan_resolution * math.pi / 648000.0
            assert ptu.limits.pan.max_position == pytest.approx(profile.pan_max * res)
        _stops_on_ctrl_c(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_ctrl_c_stops_it_even_when_started_with_sigint_ignored():
    # a shell starts a `&` job with SIGINT ignored; the emulator still stops on it
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH, "emulate", "ptu", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert "listening on" in proc.stdout.readline()
        proc.stdout.readline()
        _stops_on_ctrl_c(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_emulate_rejects_a_bad_port():
    proc = start("--port", "70000")
    _, err = proc.communicate(timeout=20)
    assert proc.returncode != 0 and "--port must be 0..65535" in err
