"""The human summary of an h3 table that `dfdcal inspect` prints."""

from __future__ import annotations

import numpy as np

from dfdcal.io.table import TableData


def summarize(table: TableData) -> str:
    """Human summary for `dfdcal inspect`: camera, range, K, k, eq. (82) residuals, kernel
    statistics and, when present, the posterior depth sigma."""
    c, d, h = table.camera, table.depth_m, table.h3.astype(np.float64)
    neg = -np.where(h < 0, h, 0).reshape(len(h), -1).sum(axis=1)
    reg = table.regularization
    lines = [
        f"table_id {table.table_id}",
        f"format {table.format_version}, dfdcal {table.dfdcal_version}, created {table.created_utc}",
        f"source sha256 {table.source_sha256} ({table.provenance.get('family', '?')})",
        f"camera: F = {c.focal_length_m * 1e3:g} mm, focus {c.focus_distance_m:g} m, pixel "
        f"{c.pixel_pitch_m * 1e6:g} um, f/{c.f_numbers[0]:g} (image 1) and f/{c.f_numbers[1]:g} (image 2)",
        f"range: {d[0]:.4f}-{d[-1]:.4f} m, K = {len(d)} entries, h3 k = {table.kernel_size}, "
        f"h1/h2 m = {table.h1.shape[-1] if table.h1 is not None else '-'}",
        f"regularization: method {reg.get('method')}, lambda_smooth {reg.get('lambda_smooth')}, "
        f"lambda_tail {reg.get('lambda_tail')}, tail power {reg.get('tail_power')}",
        f"residual eq. (82), 2-D: median {np.median(table.residual):.3f}, max "
        f"{table.residual.max():.3f} (entry {int(table.residual.argmax())}); 1-D: median "
        f"{np.median(table.residual_profile):.3f}, max {table.residual_profile.max():.3f}",
        f"h3 negative mass: median {np.median(neg):.3f}, max {neg.max():.3f}; kernel sums "
        f"{h.sum(axis=(1, 2)).min():.6f}..{h.sum(axis=(1, 2)).max():.6f}",
    ]
    if table.depth_sigma_m is not None:
        s = table.depth_sigma_m
        lines.append(f"depth sigma (posterior): {s.min() * 1e3:.2f}-{s.max() * 1e3:.2f} mm")
    return "\n".join(lines)
