"""dockpose: dynamic 6-DOF measurement for rendezvous-and-docking simulation labs.

Two measurement systems live here:

* :mod:`dockpose.wmps` -- a photoelectric scanning network (wMPS): rotating laser
  transmitters, receivers fixed on the moving body, angle constraints, pose by
  Levenberg-Marquardt (Shi et al. 2018).
* :mod:`dockpose.vision` -- monocular vision of the guide petals of two docking
  mechanisms (Liu et al. 2019).

Units inside the package: millimetres, seconds, radians.  Degrees only at the
edges (files and reports).
"""

__version__ = "0.1.0"
