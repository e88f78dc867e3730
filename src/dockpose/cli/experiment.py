"""``dockpose experiment ...``: each experiment's command lives beside its concept."""

from dockpose.cli.lazy import lazy_group

_C = "dockpose.cli."
experiment = lazy_group(
    "experiment",
    {
        "accuracy": (
            _C + "experiment_wmps",
            "accuracy",
            "Paper 000 5.1: 8 m x 8 m field, AGV at 0.2 m/s.",
        ),
        "docking": (
            _C + "experiment_wmps",
            "docking",
            "Paper 000 5.2: 40 m approach in the ten-transmitter hall.",
        ),
        "vision": (
            _C + "experiment_vision",
            "vision",
            "Paper 001: 8 groups x 243 poses, rendered and measured.",
        ),
    },
    help="The papers' experiments, reproduced on simulated raw data.",
)
