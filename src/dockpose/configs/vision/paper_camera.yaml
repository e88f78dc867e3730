# Paper 001 camera: Manta G-419B, 2048 x 2048 px, 5.5 um cells, f = 8 mm (1454.5 px), no distortion.
# A_home2C: active docking ring 400 mm in front of the camera (camera on the active hatch, looking along +z).
width: 2048
height: 2048
K:
- [1454.5454545454547, 0.0, 1023.5]
- [0.0, 1454.5454545454547, 1023.5]
- [0.0, 0.0, 1.0]
dist: [0.0, 0.0, 0.0, 0.0, 0.0]
A_home2C:
  rotation:
  - [1.0, 0.0, 0.0]
  - [0.0, 1.0, 0.0]
  - [0.0, 0.0, 1.0]
  translation: [0.0, 0.0, 400.0]
