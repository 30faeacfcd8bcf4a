"""`ols keys`: CURVE key pairs for the station link.

    ols keys generate overview --dir keys/        # keys/overview.key + keys/overview.key_secret
    ols keys list --dir keys/

Copy a client's NAME.key into each station's allow-list directory, and each station's
NAME.key to the clients; a NAME.key_secret never leaves its machine. The key folders the
worker and the console read (``--keys DIR``):

    station:  DIR/<station>.key_secret  and  DIR/allowed/<client>.key
    console:  DIR/<console>.key_secret  and  DIR/<station>.key for every station
"""
from __future__ import annotations

import argparse
import sys

from ols_app.link.keys import generate_keypair, list_keys


def _generate(args: argparse.Namespace, out=None) -> int:
    out = out or sys.stdout
    public, secret = generate_keypair(args.dir, args.name, overwrite=args.force)
    print(f"public key:  {public}  (give this to the peers: allow-list or server key)", file=out)
    print(f"secret key:  {secret}  (keep it on this machine, mode 0600)", file=out)
    return 0


def _list(args: argparse.Namespace, out=None) -> int:
    out = out or sys.stdout
    keys = list_keys(args.dir)
    if not keys:
        print(f"no keys in {args.dir}", file=out)
        return 0
    width = max(len(k.name) for k in keys)
    for k in keys:
        kinds = "+".join(w for w, p in (("public", k.public_path), ("secret", k.secret_path)) if p)
        print(f"{k.name:<{width}}  {k.public_key}  {kinds}", file=out)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "keys", help="generate and list CURVE key pairs for the station link",
        description="CURVE key pairs (ZeroMQ certificates) that authenticate and encrypt the "
        "link between stations and the overview.")
    actions = parser.add_subparsers(dest="keys_action", metavar="ACTION", required=True)
    gen = actions.add_parser("generate", help="write NAME.key (public) and NAME.key_secret",
                             description="Write a new key pair NAME.key and NAME.key_secret.")
    gen.add_argument("name", metavar="NAME", help="name of the key pair (a station or client name)")
    gen.add_argument("--dir", required=True, help="directory to write into (created if missing)")
    gen.add_argument("--force", action="store_true", help="replace an existing pair of that name")
    gen.set_defaults(func=_generate)
    lst = actions.add_parser("list", help="show the public keys in a directory",
                             description="Show name, public key and which files exist.")
    lst.add_argument("--dir", required=True, help="directory holding *.key / *.key_secret files")
    lst.set_defaults(func=_list)
