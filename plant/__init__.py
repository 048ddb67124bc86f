"""The saucer's nonlinear 6-DOF plant: components, vehicle, integration, trim and linearization.

Pure physics: no MAVLink, no sockets. See docs/model.md for frames and equations.
"""

from plant import _jit  # noqa: F401,E402  (numba cache keyed by source; before numba)
