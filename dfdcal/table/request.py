"""`dfdcal build-table` as a library call: a request, its defaults, provenance and the file.

``TableRequest`` is one build-table invocation (SOURCE, output and every option, None for
"the default"); ``build_table_file`` opens the source, resolves the defaults, builds the
table, records the command that rebuilds it and writes it. The CLI command and the demo
both call it, so a table records the same command line however it was made.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass

from dfdcal.errors import InputError
from dfdcal.io.table import TableData, write_table
from dfdcal.optics.camera import OpticsError
from dfdcal.progress import Progress
from dfdcal.table.budget import shortfall
from dfdcal.table.build import DEFAULT_ENTRIES, DEFAULT_SPACING, build_table, table_sizes
from dfdcal.table.regularization import Regularization
from dfdcal.table.solvers import MIN_KERNEL_SIZE
from dfdcal.table.source import open_source


@dataclass(frozen=True)
class TableRequest:
    """One `dfdcal build-table` invocation; None means the documented default.

    ``source`` is a psf.h5 path or "reference" (dfdcal.table.source), ``output`` the table
    file to write; the other fields are the command's options (``method`` is the solver,
    dfdcal.table.regularization.SOLVERS). InputError for contradictory options."""

    source: str
    output: str
    near_m: float
    far_m: float
    entries: int = DEFAULT_ENTRIES
    spacing: str = DEFAULT_SPACING
    kernel_size: int | None = None
    lambda_smooth: float | None = None
    lambda_tail: float | None = None
    tail_power: float | None = None
    method: str | None = None
    auto_lambda: bool = False
    posterior_samples: int = 0
    seed: int = 0

    def __post_init__(self):
        if self.auto_lambda and self.lambda_smooth is not None:
            raise InputError("--auto-lambda chooses lambda_smooth: do not give --lambda-smooth too")
        k = self.kernel_size
        if k is not None and (k < MIN_KERNEL_SIZE or k % 2 == 0):
            raise InputError(f"--kernel-size {k}: must be odd and >= {MIN_KERNEL_SIZE} (a kernel "
                             f"has a centre pixel); try {max(MIN_KERNEL_SIZE, k + 1 - k % 2)}")

    def regularization(self) -> Regularization:
        """The requested trade-offs of eq. (81), defaults filled in (ValueError if invalid)."""
        d = Regularization()
        return Regularization(d.lambda_smooth if self.lambda_smooth is None else self.lambda_smooth,
                              d.lambda_tail if self.lambda_tail is None else self.lambda_tail,
                              d.tail_power if self.tail_power is None else self.tail_power,
                              self.method or d.method)

    def command_line(self, kernel_size: int, reg: Regularization) -> str:
        """The shell line that rebuilds the table: every option spelled out with its resolved
        value (``kernel_size`` and ``reg`` as built), so it rebuilds the same table even if
        the defaults change. With --auto-lambda the chosen lambda_smooth is not given (the
        L-curve chooses it again)."""
        options = (("--output", self.output), ("--near", float(self.near_m)),
                   ("--far", float(self.far_m)), ("--entries", int(self.entries)),
                   ("--spacing", self.spacing), ("--kernel-size", int(kernel_size)),
                   ("--lambda-smooth", None if self.auto_lambda else reg.lambda_smooth),
                   ("--lambda-tail", reg.lambda_tail), ("--tail-power", reg.tail_power),
                   ("--method", reg.method), ("--auto-lambda", bool(self.auto_lambda)),
                   ("--posterior-samples", int(self.posterior_samples)), ("--seed", int(self.seed)))
        parts = ["dfdcal", "build-table", str(self.source)]
        for name, value in options:
            if value is True:
                parts.append(name)
            elif value is not None and value is not False:
                parts += [name, str(value)]
        return " ".join(shlex.quote(p) for p in parts)


def check_request(request: TableRequest, src, reg: Regularization) -> None:
    """Refuse, before any work, a request that cannot be built: a kernel wider than the
    PSFs it relates (h3 is no wider than h2 = h1 (x) h3, supports add under convolution,
    so its pixels beyond m could only be zero) or one that does not fit in memory
    (dfdcal.table.budget). InputError names the option and what to do."""
    src.lens.camera.range_side(request.near_m, request.far_m)  # OpticsError across focus
    try:
        # m over the two ends only is a lower bound of m (it never exceeds the maximum over
        # all depths), so a request refused with it is refused before sampling all depths
        _, k, m = table_sizes(src.lens, request.near_m, request.far_m, 2, "linear",
                              request.kernel_size)
        _check_memory(request, k, m, reg)
        _, k, m = table_sizes(src.lens, request.near_m, request.far_m, request.entries,
                              request.spacing, request.kernel_size)
    except ValueError as e:
        if isinstance(e, (InputError, OpticsError)):
            raise
        raise InputError(f"build-table: {e}") from None
    if k > m:
        raise InputError(f"--kernel-size {k}: wider than the PSFs h1, h2 it relates ({m} px "
                         f"over {request.near_m:g}-{request.far_m:g} m); h3 (h2 = h1 (x) h3) "
                         f"is no wider than h2: use --kernel-size {m} or less")
    _check_memory(request, k, m, reg)


def _check_memory(request: TableRequest, k: int, m: int, reg: Regularization) -> None:
    problem = shortfall(request.entries, k, m, reg.method)
    if problem:
        raise InputError(f"build-table: {problem}")


def extrapolation_warning(request: TableRequest, src) -> str | None:
    """One line when [near, far] reaches past the distances the source was calibrated at
    (``Source.calibrated_m``; the built-in reference lens has none), else None."""
    if src.calibrated_m is None:
        return None
    lo, hi = src.calibrated_m
    if lo <= min(request.near_m, request.far_m) and max(request.near_m, request.far_m) <= hi:
        return None
    return (f"warning: --near {request.near_m:g} --far {request.far_m:g} m extrapolates past "
            f"the calibrated distances {lo:.3f}-{hi:.3f} m of {request.source}: the PSF model "
            f"is not checked against measurements there")


def build_table_file(request: TableRequest, progress: Progress | None = None,
                     warn=None) -> TableData:
    """Build the table ``request`` asks for (eq. 81 per entry, dfdcal.table.build), record
    its provenance and write it to ``request.output`` (dfdcal.io.table); returns the table.

    The /provenance ``command_line`` is ``request.command_line``; ``family`` and
    ``source_sha256`` come from the source. ``progress(done, total, what)`` is called per
    entry, ``warn(line)`` with the extrapolation warning (``extrapolation_warning``).
    Invalid options, a request that cannot fit in memory (``check_request``) and a source
    without posterior samples raise InputError; a range across the focus distance raises
    OpticsError; nothing is written then."""
    src = open_source(request.source)
    try:
        reg = request.regularization()
    except ValueError as e:
        raise InputError(f"build-table: {e}") from None
    check_request(request, src, reg)
    note = extrapolation_warning(request, src)
    if note and warn:
        warn(note)
    n_post = request.posterior_samples
    try:
        post = src.posterior(n_post, request.seed) if n_post > 0 and src.posterior else None
        if n_post > 0 and post is None:
            raise InputError(f"{request.source}: has no posterior samples; omit --posterior-samples")
        table = build_table(src.lens, request.near_m, request.far_m, request.entries,
                            request.spacing, request.kernel_size, reg,
                            auto_lambda=request.auto_lambda, posterior_lenses=post,
                            measured_lens=src.measured,
                            measured_resamples=(src.measured_resamples(n_post, request.seed)
                                                if post and src.measured_resamples else ()),
                            source_sha256=src.source_sha256, provenance={"family": src.family},
                            progress=progress)
    except ValueError as e:
        if isinstance(e, (InputError, OpticsError)):
            raise
        raise InputError(f"build-table: {e}") from None
    table.provenance["command_line"] = request.command_line(table.kernel_size, reg)
    table.capture, table.source_content_sha256 = src.capture, src.content_sha256
    write_table(request.output, table)
    return table
