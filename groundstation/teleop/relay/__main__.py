"""`python -m groundstation.teleop.relay`: the relay process (started by the main process)."""

import sys

from groundstation.devices.process import helper_main
from groundstation.teleop.relay.loop import run

sys.exit(helper_main("relay", run, prog="python -m groundstation.teleop.relay",
                     description="the teleop relay process (started by the ground station)"))
