"""`python -m groundstation.teleop.relay`: the relay process (started by the main process)."""

import sys

from groundstation.teleop.relay.loop import main

sys.exit(main())
