"""The measure stage returns data: it draws no plots and no progress bars."""

import subprocess
import sys


def test_measure_modules_import_neither_matplotlib_nor_tqdm():
    code = ("import sys\n"
            "import dfdcal.measure.capture, dfdcal.measure.chart, dfdcal.measure.detect\n"
            "import dfdcal.measure.edge, dfdcal.measure.strip, dfdcal.io.chartspec\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'tqdm'))\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)
