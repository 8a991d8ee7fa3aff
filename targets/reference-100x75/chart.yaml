chart_id: dfdcal-100x75mm-R21.9px-s5-m9
format: dfdcal-chart
format_version: '1.0'
width_mm: 100.0
height_mm: 75.0
png: chart.png
pdf: chart.pdf
dpi: 300
slant_deg: 5.0
coordinates: mm, origin top-left of the chart, x right, y down
max_blur_radius_px: 21.918726
max_blur_radius_mm: 3.96666
intended_distance_m: 0.793734
mm_per_px: 0.180971
size_px_at_intended_distance: [552.573869, 414.430402]
roi_half_width_mm: 9.64887
end_trim_mm: 5.172769
clearance_mm: 13.977473
aruco_dictionary: DICT_4X4_50
marker_cell_mm: 1.747184
markers:
- id: 9
  corners_mm:
  - [1.747184, 1.747184]
  - [12.230289, 1.747184]
  - [12.230289, 12.230289]
  - [1.747184, 12.230289]
- id: 10
  corners_mm:
  - [87.769711, 1.747184]
  - [98.252816, 1.747184]
  - [98.252816, 12.230289]
  - [87.769711, 12.230289]
- id: 11
  corners_mm:
  - [1.747184, 62.769711]
  - [12.230289, 62.769711]
  - [12.230289, 73.252816]
  - [1.747184, 73.252816]
rectangles:
- id: 0
  corners_mm:
  - [17.901182, 13.977473]
  - [43.011264, 16.17432]
  - [39.087554, 61.022527]
  - [13.977473, 58.82568]
- id: 1
  corners_mm:
  - [60.912446, 13.977473]
  - [86.022527, 16.17432]
  - [82.098818, 61.022527]
  - [56.988736, 58.82568]
edges:
- id: 0
  rect: 0
  p0_mm: [17.901182, 13.977473]
  p1_mm: [43.011264, 16.17432]
  roi_p0_mm: [23.054268, 14.428309]
  roi_p1_mm: [37.858178, 15.723483]
  normal_to_light: [0.087155743, -0.996194698]
  dark_side: right
  orientation: horizontal
- id: 1
  rect: 0
  p0_mm: [43.011264, 16.17432]
  p1_mm: [39.087554, 61.022527]
  roi_p0_mm: [42.560427, 21.327405]
  roi_p1_mm: [39.538391, 55.869442]
  normal_to_light: [0.996194698, 0.087155743]
  dark_side: right
  orientation: vertical
- id: 2
  rect: 0
  p0_mm: [39.087554, 61.022527]
  p1_mm: [13.977473, 58.82568]
  roi_p0_mm: [33.934469, 60.571691]
  roi_p1_mm: [19.130558, 59.276517]
  normal_to_light: [-0.087155743, 0.996194698]
  dark_side: right
  orientation: horizontal
- id: 3
  rect: 0
  p0_mm: [13.977473, 58.82568]
  p1_mm: [17.901182, 13.977473]
  roi_p0_mm: [14.428309, 53.672595]
  roi_p1_mm: [17.450346, 19.130558]
  normal_to_light: [-0.996194698, -0.087155743]
  dark_side: right
  orientation: vertical
- id: 4
  rect: 1
  p0_mm: [60.912446, 13.977473]
  p1_mm: [86.022527, 16.17432]
  roi_p0_mm: [66.065531, 14.428309]
  roi_p1_mm: [80.869442, 15.723483]
  normal_to_light: [0.087155743, -0.996194698]
  dark_side: right
  orientation: horizontal
- id: 5
  rect: 1
  p0_mm: [86.022527, 16.17432]
  p1_mm: [82.098818, 61.022527]
  roi_p0_mm: [85.571691, 21.327405]
  roi_p1_mm: [82.549654, 55.869442]
  normal_to_light: [0.996194698, 0.087155743]
  dark_side: right
  orientation: vertical
- id: 6
  rect: 1
  p0_mm: [82.098818, 61.022527]
  p1_mm: [56.988736, 58.82568]
  roi_p0_mm: [76.945732, 60.571691]
  roi_p1_mm: [62.141822, 59.276517]
  normal_to_light: [-0.087155743, 0.996194698]
  dark_side: right
  orientation: horizontal
- id: 7
  rect: 1
  p0_mm: [56.988736, 58.82568]
  p1_mm: [60.912446, 13.977473]
  roi_p0_mm: [57.439573, 53.672595]
  roi_p1_mm: [60.461609, 19.130558]
  normal_to_light: [-0.996194698, -0.087155743]
  dark_side: right
  orientation: vertical
