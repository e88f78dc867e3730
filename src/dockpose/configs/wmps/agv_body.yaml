# AGV body for the 8 m x 8 m accuracy field (paper 000, 5.1): six receivers spread
# over about 1 m on the AGV top, BCS origin at the top centre, +X forward, +Z up (mm).
# The receivers sit at different heights (0 to 150 mm), so the set is not planar.
receivers:
- id: R1
  position: [480.0, 0.0, 120.0]
- id: R2
  position: [240.0, 415.0, 30.0]
- id: R3
  position: [-240.0, 415.0, 150.0]
- id: R4
  position: [-480.0, 0.0, 60.0]
- id: R5
  position: [-240.0, -415.0, 0.0]
- id: R6
  position: [240.0, -415.0, 90.0]
