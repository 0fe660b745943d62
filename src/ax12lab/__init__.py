"""ax12lab: model, identify, simulate and control the Dynamixel AX-12 servo.

Layers (imports point down only)::

    experiments, cli
    control        identify
    bus            sim.device / sim.bus / sim.cm510
    link           protocol
    sim.plant
    model

SI units everywhere in the API (rad, rad/s, V, s); raw register units only at
the protocol edge.
"""

from ax12lab.model import ServoParams
from ax12lab.servo import AX12, Bus

__all__ = ["AX12", "Bus", "ServoParams"]
__version__ = "0.1.0"
