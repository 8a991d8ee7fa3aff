"""`python -m dfdcal` runs the CLI."""

from dfdcal.cli import main

main()
