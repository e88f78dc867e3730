# A 2 m scale bar for `dockpose network calibrate`: two receivers 2000 mm apart on the bar's x axis
# (bar frame, mm). Measure your bar's length with a tracker or CMM and pass it as --bar-length-mm,
# or write your own bar with `dockpose network bar-template --length-mm L --out bar.yaml`.
receivers:
- id: B1
  position: [-1000.0, 0.0, 0.0]
- id: B2
  position: [1000.0, 0.0, 0.0]
