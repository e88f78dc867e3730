"""``dockpose wmps ...``: simulate raw events, solve poses, locate single receivers."""

from dockpose.cli.lazy import lazy_group

_C = "dockpose.cli."
wmps = lazy_group(
    "wmps",
    {
        "simulate": (_C + "wmps_simulate", "simulate", "Simulate raw sync/plane events."),
        "solve": (_C + "wmps_solve", "solve", "Measure body poses at time nodes from events."),
        "locate": (_C + "wmps_solve", "locate", "3-D coordinates of single receivers."),
        "replay": (_C + "wmps_live", "replay", "Play an events file as UDP datagrams."),
        "live": (_C + "wmps_live", "live", "Solve poses live from UDP events; publish them."),
    },
    help="Photoelectric scanning network (paper 000).",
)
