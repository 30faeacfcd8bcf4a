"""CURVE key files: generation, loading, allow-lists, and clear errors for bad files."""
import stat

import pytest
import zmq
from zmq.utils import z85

from ols_app.link.errors import LinkError
from ols_app.link.keys import (
    LinkSecurity, allowed_keys, generate_keypair, list_keys, load_keypair, load_public,
)


def test_generated_pair_is_a_real_curve_pair(tmp_path):
    public_path, secret_path = generate_keypair(tmp_path / "keys", "station-1")
    assert public_path == tmp_path / "keys" / "station-1.key"
    assert secret_path == tmp_path / "keys" / "station-1.key_secret"
    public, secret = load_keypair(secret_path)
    assert len(z85.decode(public)) == 32 and len(z85.decode(secret)) == 32
    assert zmq.curve_public(secret) == public          # derived independently by libzmq
    assert load_public(public_path) == public
    assert b"secret-key" not in public_path.read_bytes()  # the public file holds no secret
    assert stat.S_IMODE(secret_path.stat().st_mode) == 0o600


def test_existing_pairs_are_kept_unless_overwritten(tmp_path):
    _, secret_path = generate_keypair(tmp_path, "ov")
    first = load_keypair(secret_path)
    with pytest.raises(LinkError, match=r"ov.key exists; pass overwrite \(--force\)"):
        generate_keypair(tmp_path, "ov")
    assert load_keypair(secret_path) == first
    generate_keypair(tmp_path, "ov", overwrite=True)
    assert load_keypair(secret_path) != first


@pytest.mark.parametrize("name", ["", "../evil", "a/b", ".hidden", "x" * 65, "ov.key", "sp ace"])
def test_bad_names_are_refused(tmp_path, name):
    with pytest.raises(LinkError, match="key name"):
        generate_keypair(tmp_path, name)
    assert not any(tmp_path.iterdir())


def test_bad_key_files_give_clear_errors(tmp_path):
    public_path, secret_path = generate_keypair(tmp_path, "a")
    with pytest.raises(LinkError, match=r"does not exist.*ols keys generate"):
        load_public(tmp_path / "missing.key")
    with pytest.raises(LinkError, match="holds no secret key"):
        load_keypair(public_path)
    junk = tmp_path / "junk.key"
    junk.write_text("hello\n")
    with pytest.raises(LinkError, match="not a ZeroMQ certificate"):
        load_public(junk)
    short = tmp_path / "short.key"
    short.write_text('curve\n    public-key = "abc"\n')
    with pytest.raises(LinkError, match="40-character Z85"):
        load_public(short)
    # a secret file whose public line belongs to another pair
    _, other_secret = generate_keypair(tmp_path, "b")
    mixed = tmp_path / "mixed.key_secret"
    text = other_secret.read_text().replace(load_keypair(other_secret)[0].decode(),
                                            load_public(public_path).decode())
    mixed.write_text(text)
    with pytest.raises(LinkError, match="does not belong to the secret key"):
        load_keypair(mixed)
    with pytest.raises(LinkError, match="are not one pair"):
        LinkSecurity(secret_path=secret_path, public_path=tmp_path / "b.key").keypair()


def test_list_and_allow_list(tmp_path):
    pub_a, _ = generate_keypair(tmp_path / "k", "alpha")
    generate_keypair(tmp_path / "k", "beta")
    infos = list_keys(tmp_path / "k")
    assert [i.name for i in infos] == ["alpha", "beta"]
    assert infos[0].public_key.encode() == load_public(pub_a)
    assert infos[0].public_path and infos[0].secret_path
    allow = tmp_path / "allow"
    allow.mkdir()
    with pytest.raises(LinkError, match="holds no \\*.key public certificates"):
        allowed_keys(allow)
    (allow / "alpha.key").write_bytes(pub_a.read_bytes())
    assert allowed_keys(allow) == [load_public(pub_a)]
    with pytest.raises(LinkError, match="allow-list directory .* does not exist"):
        allowed_keys(tmp_path / "nowhere")
    with pytest.raises(LinkError, match="key directory .* does not exist"):
        list_keys(tmp_path / "nowhere")


def test_security_settings_constructors(tmp_path):
    server = LinkSecurity.server(tmp_path / "s.key_secret", tmp_path / "allow")
    client = LinkSecurity.client(tmp_path / "c.key_secret", tmp_path / "s.key")
    assert server.allow_dir == tmp_path / "allow" and server.server_public_path is None
    assert client.server_public_path == tmp_path / "s.key" and client.allow_dir is None


def test_key_folder_layouts_of_station_and_console(tmp_path):
    from ols_app.link.keys import client_security, server_security

    station, console = tmp_path / "station", tmp_path / "console"
    generate_keypair(station, "st1")
    pub_console, _ = generate_keypair(console, "overview")
    (station / "allowed").mkdir()
    (station / "allowed" / "overview.key").write_bytes(pub_console.read_bytes())
    pub_st2, _ = generate_keypair(tmp_path / "other" / "st2", "st2")
    for sid, pub in (("st1", station / "st1.key"), ("st2", pub_st2)):  # every station's public key
        (console / f"{sid}.key").write_bytes(pub.read_bytes())
    srv = server_security(station, "st1")
    assert srv.secret_path == station / "st1.key_secret" and srv.allow_dir == station / "allowed"
    cli = client_security(console)
    assert cli.secret_path == console / "overview.key_secret" and cli.server_public_path == console
    assert cli.server_key_for("st1") == load_public(station / "st1.key")
    assert cli.server_key_for("st2") == load_public(tmp_path / "other" / "st2" / "st2.key")
    with pytest.raises(LinkError, match="st3.key does not exist"):
        cli.server_key_for("st3")
    generate_keypair(console, "spare")
    with pytest.raises(LinkError, match="expected exactly one \\*.key_secret.*overview.key_secret, spare.key_secret"):
        client_security(console)
    assert client_security(console, "spare").secret_path == console / "spare.key_secret"
    with pytest.raises(LinkError, match="st9.key_secret does not exist"):
        server_security(station, "st9")
    (station / "allowed" / "overview.key").unlink()
    with pytest.raises(LinkError, match="holds no"):
        server_security(station, "st1")
