"""The `torqueopt` command line (Typer): `app`, and `main` for the console script."""

from torqueopt_cli.cli.main import app, main

__all__ = ["app", "main"]
