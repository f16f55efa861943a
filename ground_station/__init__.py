"""``ppmc-gcs``, the command-line ground station (see ``ground_station.cli``).

pymavlink picks MAVLink 1 or 2 message classes when ``pymavlink.mavutil`` is first imported,
and the MAVLink 1 classes lack ``mission_type``; the package switches to MAVLink 2 here, before
any of its modules can import pymavlink.
"""

import os

os.environ["MAVLINK20"] = "1"
