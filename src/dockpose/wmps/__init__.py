"""wMPS photoelectric scanning network: models, simulator, solvers (paper 000).

Frames: GCS (global field frame), LCS_k (transmitter k), BCS (body).  Lengths
mm, times s, angles rad.
"""
