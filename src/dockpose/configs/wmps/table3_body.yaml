# Paper 000 Table 3: the six receivers on the tracker, in the tracker (body) frame, mm.
receivers:
- id: R1
  position: [26.50574, 90.78495, -717.903]
- id: R2
  position: [-1341.47, -107.701, -347.504]
- id: R3
  position: [-672.933, -132.863, 1127.775]
- id: R4
  position: [203.7144, -133.301, 888.5487]
- id: R5
  position: [703.7625, 147.1231, -874.912]
- id: R6
  position: [1080.416, 135.9563, -76.005]
