"""`python -m dfdcal` runs the CLI."""

from dfdcal.launch import main

main()
