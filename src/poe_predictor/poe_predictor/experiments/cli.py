"""`pushcell experiment ID ...`: reproduce the thesis experiments (entry point group pushcell.commands)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("experiment", help="reproduce a thesis experiment (Tables 5.1, 6.1)")
    parser.set_defaults(func=lambda args: 1)
