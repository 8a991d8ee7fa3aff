"""All figures of dfdcal. The stages return data; the CLI or the demo asks for a figure here.

Importing this package selects matplotlib's non-interactive Agg backend once, for every
plots module (figures are only ever written to files).
"""

import matplotlib

matplotlib.use("Agg")
