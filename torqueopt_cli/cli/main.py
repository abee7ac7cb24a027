"""The `torqueopt` command line: `app` with every command group registered, and `main`."""

# Each command group's module registers its commands on `app` when it is imported.
from torqueopt_cli.cli import accuracy, compare, export, listing, paper, sweep  # noqa: F401
from torqueopt_cli.cli.common import app, main

__all__ = ["app", "main"]
