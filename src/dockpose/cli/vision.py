"""``dockpose vision ...``: render images, measure poses, calibrate the camera."""

from dockpose.cli.lazy import lazy_group

_C = "dockpose.cli."
vision = lazy_group(
    "vision",
    {
        "render": (_C + "vision_render", "render", "Render petal images, frames and truth files."),
        "calibrate": (
            _C + "vision_calibrate",
            "calibrate",
            "Calibrate camera intrinsics from chessboard images.",
        ),
        "chessboard": (
            _C + "vision_calibrate",
            "chessboard",
            "Render chessboard calibration views through a camera.",
        ),
        "measure": (_C + "vision_measure", "measure", "Measure P2A from the frames file."),
        "live": (_C + "vision_live", "live", "Measure P2A live from frames; publish it."),
    },
    help="Monocular vision of the docking mechanisms' guide petals (paper 001).",
)
