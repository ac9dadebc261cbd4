"""3D Slicer bridge: OpenIGTLink messages, the BRP workphase state machine, the server.

Needs the ``slicer`` extra (``pip install trusbot[slicer]``: pyigtl).
"""

from .brp import TRANSITIONS, BRPController, Phase
from .messages import Status, StatusMessage, read_message
from .server import BRPServer

__all__ = ["BRPController", "BRPServer", "Phase", "TRANSITIONS", "Status", "StatusMessage",
           "read_message"]
