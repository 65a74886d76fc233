"""The harness's `rndf` subcommands, registered through the `rndf.commands` entry point."""

from __future__ import annotations

import argparse

from rndf_harness import cli_eval, cli_models, cli_stack, cli_tasks


def register(sub: argparse._SubParsersAction) -> None:
    for module in (cli_eval, cli_models, cli_tasks, cli_stack):
        module.register(sub)
