"""`dfdcal validate`: check a table against every MUST of docs/table-format.md."""

from __future__ import annotations

import sys

import click


@click.command(short_help="Check a table against every MUST of the format spec (exit 0/1).")
@click.argument("table", type=click.Path(dir_okay=False))
def validate(table):
    """Check every MUST of docs/table-format.md and the checksums: exit 0 if valid, else 1."""
    from dfdcal.io.table import validate as check

    problems = check(table)
    for p in problems:
        click.echo(f"{table}: {p}")
    if problems:
        click.echo(f"{table}: INVALID ({len(problems)} violation(s))")
        sys.exit(1)
    click.echo(f"{table}: valid h3 table (format 1.x)")
