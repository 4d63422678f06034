"""The flight core: the vehicle model, frames, trajectories, the mixer and the paper's
control law (``control/``: observers, position backstepping, attitude sliding mode, the
command filter, the composed controller).

Owns every equation of the law and the model. Imports only ``quadctl.core``, the standard
library and numpy, with no I/O and no clock: the daemon, the simulators and the tools all
step it with the times they are given (tests/test_architecture.py).
"""
