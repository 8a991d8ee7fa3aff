"""`python -m dfdcal` runs the CLI."""

from .cli import main

main()
