"""`ols sim run`'s options are checked before any worker starts: an unknown station, an
operator on a station not in the run, a believed deployment that is not the scenario's."""
from pathlib import Path

import pytest

from ols_app.cli import main
from ols_app.commands.simstack import SimStack
from ols_app.config.deployment import load_deployment, save_deployment
from ols_app.errors import OlsError
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "default_field_errors.toml"


@pytest.mark.parametrize("extra,message", [
    (["--stations", "O,T9"], "T9"),
    (["--stations", "O,T1", "--operator", "T2"], "--operator: station 'T2' is not among"),
    (["--operator", "O:nothing"], "no target with id 'nothing'"),
    (["--duration", "-5"], "--duration"),
])
def test_bad_options_are_named_and_nothing_starts(tmp_path, capsys, extra, message):
    rc = main(["sim", "run", "--scenario", str(SCENARIO), "--report", str(tmp_path / "r"), *extra])
    assert rc == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r" / "logs").exists()  # no worker was started


def test_a_believed_deployment_must_hold_the_scenarios_stations(tmp_path):
    sc = load_scenario(SCENARIO)
    dep = load_deployment(ROOT / "resources" / "deployments" / "spilberk.toml")
    save_deployment(dep, tmp_path / "other.toml")
    with pytest.raises(OlsError, match="differ from the scenario's"):
        SimStack(sc, config=tmp_path / "other.toml")


def test_the_workers_are_told_the_believed_deployment(tmp_path):
    sc = load_scenario(SCENARIO)
    save_deployment(sc.deployment, tmp_path / "corrected.toml")
    stack = SimStack(sc, config=tmp_path / "corrected.toml", stations=["O"])
    cmd = stack.worker_command("O")
    assert cmd[cmd.index("--config") + 1] == str(tmp_path / "corrected.toml")
    assert cmd[cmd.index("--scenario") + 1] == str(SCENARIO)  # the world stays the scenario's
    assert "--config" not in SimStack(sc, stations=["O"]).worker_command("O")
