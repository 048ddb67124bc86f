"""Monitoring station (``hil-gcs``): .tlog logging, Rerun display, reports, take-off and land.

pymavlink picks its wire protocol when first imported, so MAVLink 2 is selected here, before any
submodule imports it.
"""

import os

os.environ["MAVLINK20"] = "1"
