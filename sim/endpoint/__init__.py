"""The MAVLink side of the simulator: :class:`VehicleEndpoint` around :class:`sim.physics.Plant`, one role per
module (see :mod:`sim.endpoint.vehicle_endpoint`)."""

from sim.endpoint.options import SimOptions
from sim.endpoint.vehicle_endpoint import VehicleEndpoint

__all__ = ["SimOptions", "VehicleEndpoint"]
