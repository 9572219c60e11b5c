"""``vk setup hpipm``: fetch the optional AVX2 HPIPM build into the user cache (:mod:`vk.service.setup`)."""

from __future__ import annotations

import argparse
import json

from vk.cli.common import command, json_option

__all__ = ["add_parser"]


def _cmd_setup_hpipm(args: argparse.Namespace) -> int:
    from vk.service.setup import SetupError, fetch_hpipm, hpipm_status

    if args.status:
        print(json.dumps(hpipm_status(), indent=2))
        return 0
    try:
        fetch_hpipm(force=args.force, log=print if not args.json else (lambda *_: None))
    except SetupError as exc:
        print(f"vk setup hpipm: {exc}; the MPC keeps the CasADi wheel's generic HPIPM build")
        return 3
    if args.json:
        print(json.dumps(hpipm_status(), indent=2))
    return 0


def add_parser(sub) -> None:
    setup = sub.add_parser("setup", help="optional accelerators, fetched once into the user cache")
    ssub = setup.add_subparsers(dest="setup", required=True, metavar="WHAT")
    h = command(ssub, "hpipm", _cmd_setup_hpipm, "fetch HPIPM + BLASFEO built for AVX2 (the MPC's QP, ~2.5x faster)")
    h.add_argument("--force", action="store_true", help="fetch again even if it is there")
    h.add_argument("--status", action="store_true", help="print which builds are there and which one is used")
    json_option(h)
