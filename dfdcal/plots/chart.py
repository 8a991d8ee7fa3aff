"""The printable chart: a vector PDF at 100 % scale, drawn from a chart spec."""

from __future__ import annotations

from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle

from dfdcal.io.atomic import atomic_path
from dfdcal.measure.chart import marker_cells

#: Height of the footer below the chart area (chart id and a scale bar), mm.
FOOTER_MM = 14.0


def write_chart_pdf(path, spec) -> None:
    """Vector chart at 100 % scale, with a footer below the chart area: chart id and a
    printed scale bar to check the print scale. ``path`` is usually ``spec["pdf"]`` beside
    the chart.yaml that :func:`dfdcal.measure.chart.write_chart` wrote."""
    W, H = spec["width_mm"], spec["height_mm"]
    fig = Figure(figsize=(W / 25.4, (H + FOOTER_MM) / 25.4))
    ax = fig.add_axes((0, FOOTER_MM / (H + FOOTER_MM), 1, H / (H + FOOTER_MM)))
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.axis("off")
    for rect in spec["rectangles"]:
        ax.add_patch(Polygon(rect["corners_mm"], closed=True, fc="black", ec="none", aa=False))
    for (a0, b0, a1, b1) in marker_cells(spec):
        ax.add_patch(Rectangle((a0, b0), a1 - a0, b1 - b0, fc="black", ec="none", aa=False))
    foot = fig.add_axes((0, 0, 1, FOOTER_MM / (H + FOOTER_MM)))
    foot.set_xlim(0, W)
    foot.set_ylim(FOOTER_MM, 0)
    foot.axis("off")
    bar = max(10, int(0.5 * W // 10 * 10))
    x0 = 5.0
    foot.plot([x0, x0 + bar], [4, 4], color="black", lw=0.6)
    for t in range(0, bar + 1, 10):
        foot.plot([x0 + t, x0 + t], [2.5, 4], color="black", lw=0.4)
        foot.text(x0 + t, 2.2, f"{t}", fontsize=4, ha="center", va="bottom")
    foot.text(x0 + bar + 2, 4, "mm: check this bar measures exactly as labelled (print at 100 %)",
              fontsize=4, va="center")
    foot.text(x0, 9, f"{spec['chart_id']}   {W:g} x {H:g} mm, max blur "
              f"{spec['max_blur_radius_px']:g} px "
              f"at {spec['intended_distance_m']:g} m, ArUco {spec['aruco_dictionary']} ids "
              f"{', '.join(str(m['id']) for m in spec['markers'])}", fontsize=4, va="center")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="pdf", metadata={"CreationDate": None})


