"""A click group whose sub-commands live in other modules, imported on first use."""

from __future__ import annotations

import importlib

import click


class LazyGroup(click.Group):
    """Sub-commands given as ``{name: (module, attribute, one-line help)}``.

    Keeps ``--help`` fast and lets each concept own its command module.
    """

    def __init__(self, *args, lazy_commands: dict[str, tuple[str, str, str]], **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_commands = lazy_commands

    def list_commands(self, ctx):
        return sorted(set(self.lazy_commands) | set(super().list_commands(ctx)))

    def get_command(self, ctx, name):
        if name in self.commands:
            return self.commands[name]
        if name not in self.lazy_commands:
            return None
        module_name, attr, _ = self.lazy_commands[name]
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:  # that part is not built (yet)
                return None
            raise
        return getattr(module, attr)

    def format_commands(self, ctx, formatter):
        rows = []
        for name in self.list_commands(ctx):
            if name in self.lazy_commands:
                rows.append((name, self.lazy_commands[name][2]))
            else:
                rows.append((name, self.commands[name].get_short_help_str()))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def lazy_group(name: str, commands: dict[str, tuple[str, str, str]], help: str):
    """Make a :class:`LazyGroup` named ``name``."""
    return LazyGroup(name=name, lazy_commands=commands, help=help)
