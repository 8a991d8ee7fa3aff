"""The measure stage: edge charts and captures -> ESF, LSF, MTF per edge.

chart (design, layout, raster; `dfdcal target`), detect (the chart in a photograph),
strip and edge (the slanted-edge method on one edge), capture (frames -> edges of one
capture, and a whole manifest; `dfdcal measure`).
"""
