"""`ols keys generate / list`: files written, keys usable by the link, errors as one line."""
import argparse
import stat

import pytest
import zmq

from ols_app.commands import keys as keys_command
from ols_app.errors import OlsError
from ols_app.link.keys import load_keypair, load_public


def run(argv):
    """Parse and run like the `ols` entry point does with this module registered."""
    parser = argparse.ArgumentParser(prog="ols")
    keys_command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_generate_writes_a_usable_pair_and_list_shows_it(tmp_path, capsys):
    folder = tmp_path / "keys"
    assert run(["keys", "generate", "overview", "--dir", str(folder)]) == 0
    out = capsys.readouterr().out
    assert str(folder / "overview.key") in out and str(folder / "overview.key_secret") in out
    public, secret = load_keypair(folder / "overview.key_secret")
    assert zmq.curve_public(secret) == public
    assert stat.S_IMODE((folder / "overview.key_secret").stat().st_mode) == 0o600

    run(["keys", "generate", "st1", "--dir", str(folder)])
    capsys.readouterr()
    assert run(["keys", "list", "--dir", str(folder)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["overview", "st1"]
    assert lines[0].split()[1] == public.decode() and lines[0].split()[2] == "public+secret"
    assert lines[1].split()[1] == load_public(folder / "st1.key").decode()


def test_generate_keeps_an_existing_pair_unless_forced(tmp_path, capsys):
    run(["keys", "generate", "st1", "--dir", str(tmp_path)])
    before = load_public(tmp_path / "st1.key")
    with pytest.raises(OlsError, match="exists; pass overwrite \\(--force\\)"):
        run(["keys", "generate", "st1", "--dir", str(tmp_path)])
    assert load_public(tmp_path / "st1.key") == before
    run(["keys", "generate", "st1", "--dir", str(tmp_path), "--force"])
    assert load_public(tmp_path / "st1.key") != before


def test_errors_are_named(tmp_path, capsys):
    with pytest.raises(OlsError, match="key name '../x'"):
        run(["keys", "generate", "../x", "--dir", str(tmp_path)])
    with pytest.raises(OlsError, match="does not exist"):
        run(["keys", "list", "--dir", str(tmp_path / "nowhere")])
    assert run(["keys", "list", "--dir", str(tmp_path)]) == 0
    assert "no keys" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        run(["keys", "generate", "x"])  # --dir is required
