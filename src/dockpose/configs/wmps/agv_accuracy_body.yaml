# Paper 000 5.1: six receivers on the AGV of the accuracy experiment (BCS, mm).
# The BCS origin is on the floor under the AGV centre, x forward, z up.  The
# receivers sit in a loop (radius 600 mm) at heights 1300-1750 mm, staggered so
# that they are not coplanar, inside the +-22.5 deg fans of the floor
# transmitters (heads at 1400-2000 mm) everywhere in the 8 m x 8 m field.
receivers:
- id: R1
  position: [600.0, 0.0, 1300.0]
- id: R2
  position: [300.0, 520.0, 1700.0]
- id: R3
  position: [-300.0, 520.0, 1400.0]
- id: R4
  position: [-600.0, 0.0, 1750.0]
- id: R5
  position: [-300.0, -520.0, 1350.0]
- id: R6
  position: [300.0, -520.0, 1650.0]
