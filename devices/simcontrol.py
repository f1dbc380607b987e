"""The simulator's scenario-control protocol on `sim/{vehicle}/control`: its limits.

Both ends share them: the ground station's `/api/sim` validates bodies against them before
anything is sent, and the simulator refuses anything past them (docs/interfaces.md).
"""

MAX_IMPULSE_NS = 20.0  # |J| of one tip impact, N s
MAX_FAN_N = 50.0  # steady fan force and gust amplitude at the tip, N
MAX_PARCEL_KG = 5.0  # a parcel picked up at the tip, kg
MAX_PAYLOAD_KG = 6.0  # the whole payload at the tip, kg
