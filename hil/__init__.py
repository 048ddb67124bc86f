"""MAVLink side of the saucer HIL: link layer, wire conversions, autopilot, processes.

pymavlink picks its wire protocol when first imported, so MAVLink 2 is selected here, before any
submodule imports it.
"""

import os

os.environ["MAVLINK20"] = "1"
