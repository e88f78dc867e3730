"""Monocular vision of the guide petals of two docking mechanisms (paper 001).

Frames: C (camera, OpenCV), A (active mechanism), P (passive mechanism),
A_home (active mechanism at home).  Lengths mm, angles rad, pixels px.
"""
