"""franka-sim's FCI server with a push on the hand, for the contact-limit test.

The simulated server reports the robot's external force estimate (O_F_ext_hat_K) as zeros.
This wrapper starts the same server (its arguments are run-franka-sim-server's) and, while
the file named by KISGMM_PUSH_FILE holds a number, reports that force (N) along the base
frame's z in every state it sends. The file is read at most every 20 ms, so the 1 kHz loop
is not slowed by it.
"""
import os
import sys
import time

import franka_sim.robot_state as robot_state
from franka_sim.run_server import main

PUSH_FILE = os.environ["KISGMM_PUSH_FILE"]
_read = {"at": 0.0, "force_n": 0.0}


def _force_n() -> float:
    now = time.monotonic()
    if now - _read["at"] > 0.02:
        _read["at"] = now
        try:
            with open(PUSH_FILE) as f:
                _read["force_n"] = float(f.read().strip() or 0.0)
        except (OSError, ValueError):
            _read["force_n"] = 0.0
    return _read["force_n"]


_pack = robot_state.RobotState.pack_state


def _pack_pushed(self) -> bytes:
    self.state["O_F_ext_hat_K"] = [0.0, 0.0, _force_n(), 0.0, 0.0, 0.0]
    return _pack(self)


robot_state.RobotState.pack_state = _pack_pushed

if __name__ == "__main__":
    sys.argv[0] = "run-franka-sim-server"
    sys.exit(main())
