"""What several of the harness's commands share."""

from __future__ import annotations

import argparse


def add_weights_argument(parser: argparse.ArgumentParser, when: str = "") -> None:
    """--weights as every command that loads NDF models takes it; `when` qualifies it, e.g. "for ndf: "."""
    parser.add_argument(
        "--weights",
        default="",
        help=f"{when}an NDF weights file or a folder of them (several joined by ':', the first that names a category serves it) instead of the shipped ones",
    )
