"""A click group whose subcommands are imported only when used.

Keeps ``ax12lab --help`` fast: numba, scipy and matplotlib load only for the
commands that need them.
"""

from __future__ import annotations

import importlib

import click


class LazyGroup(click.Group):
    """Group taking ``lazy={"name": "module.path:attribute"}``."""

    def __init__(self, *args: object, lazy: dict[str, str] | None = None, **kwargs: object):
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.lazy = dict(lazy or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy:
            module_name, attr = self.lazy[cmd_name].split(":")
            return getattr(importlib.import_module(module_name), attr)
        return super().get_command(ctx, cmd_name)
