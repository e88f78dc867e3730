"""Live measurement: raw events and frames in, one versioned pose message stream out.

``docs/live.md`` walks through it; ``docs/stream-format.md`` is the reference of
the event datagram and the pose message.  :func:`subscribe` is the client side.
"""

from dockpose.stream.client import Gap, subscribe
from dockpose.stream.messages import MESSAGE_VERSION, PoseMessage, Quality

__all__ = ["MESSAGE_VERSION", "Gap", "PoseMessage", "Quality", "subscribe"]
