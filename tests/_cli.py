"""Run the `dfdcal` command line in-process for tests: (exit code, stdout, stderr)."""


def run_cli(argv, capsys):
    from dfdcal.cli import main

    try:
        main([str(a) for a in argv])
        code = 0
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err
