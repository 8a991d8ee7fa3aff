"""`dfdcal target`: a printable slanted-edge chart (PDF, PNG, chart.yaml)."""

from __future__ import annotations

import click

from dfdcal.cli.options import camera_options, make_camera, output_options


@click.command(short_help="Printable edge chart for a max blur: PDF, PNG, spec.")
@output_options
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--width-mm", type=float, required=True, help="Chart width (printed size).")
@click.option("--height-mm", type=float, required=True, help="Chart height (printed size).")
@click.option("--dpi", type=int, default=600, show_default=True, help="Resolution of chart.png.")
@click.option("--slant-deg", type=float, default=5.0, show_default=True,
              help="Rotation of the edges from the image axes (ISO 12233 uses about 5).")
@click.option("--max-blur-px", type=float, default=None,
              help="Largest blur radius to design for [default: the largest `dfdcal plan` "
              "predicts over the calibration distances at the larger aperture].")
@camera_options
def target(out_dir, width_mm, height_mm, dpi, slant_deg, max_blur_px, focal_length_mm, focus_m,
           f1, f2, pixel_um, near, far):
    """Printable slanted-edge chart: chart.pdf (vector, 100 %), chart.png, chart.yaml.

    The chart is made for a maximum blur radius: its edges are long enough, and far enough
    from each other, the markers and the border (edge strips of 2.25 R + 4 px, clearance
    R more), to measure the whole blur at the distance where the camera options put the
    largest blur (the near end of the calibration distances, at the larger aperture). The
    chart must be fully in view there; the command prints its size in pixels.
    """
    from pathlib import Path

    from dfdcal.measure.chart import design_for_camera, write_chart
    from dfdcal.plots.chart import write_chart_pdf

    cam = make_camera(focal_length_mm, focus_m, f1, f2, pixel_um)
    design = design_for_camera(cam, near, far, width_mm, height_mm, slant_deg, dpi, max_blur_px)
    spec = write_chart(out_dir, design)
    write_chart_pdf(Path(out_dir) / spec["pdf"], spec)
    w, h = spec["size_px_at_intended_distance"]
    click.echo(f"wrote chart.pdf, chart.png, chart.yaml to {out_dir}: {spec['chart_id']}, "
               f"{len(spec['rectangles'])} rectangles, {len(spec['edges'])} edges, markers "
               f"{[m['id'] for m in spec['markers']]} ({spec['aruco_dictionary']})")
    click.echo(f"designed for blur radius {spec['max_blur_radius_px']:.1f} px at "
               f"{spec['intended_distance_m']:.3f} m, where the chart spans {w:.0f} x {h:.0f} px "
               f"({spec['mm_per_px']:.3f} mm/px); print chart.pdf at 100 % and check its scale bar")
