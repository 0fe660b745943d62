"""``ax12lab sim``: the simulated AX-12 bus and simulated recordings."""

from __future__ import annotations

import click

from ax12lab.cli._lazy import LazyGroup

SIM_COMMANDS: dict[str, str] = {
    "serve": "ax12lab.cli.serve_cmd:serve",
    "record": "ax12lab.cli.record_cmd:record",
}


@click.group(cls=LazyGroup, lazy=SIM_COMMANDS)
def sim() -> None:
    """The simulated AX-12: serve it on a pseudo-terminal, or record experiments from it."""
