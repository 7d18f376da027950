"""PX4 zenoh bridge benchmarks (numbers, no asserts): ``hexa bench --only px4_zenoh``.

- codec: encode + decode of each message through rosbags' CDR (the app's
  and the plant's per-message cost), µs median; target <= 20 µs.
- the links (250 Hz real time with the plant in its own process, lockstep
  paper-sim, side by side with MAVLink): ``sitl.bench.zenoh``, group
  ``px4_zenoh_link`` (the flight stack imports nothing of the harness).
"""
from __future__ import annotations

import time

import numpy as np

from . import convert as cv
from .messages import TOPICS, registry


def codec(n: int = 3000) -> dict:
    reg = registry()
    out = {}
    x = np.r_[0.4, 0.0, -1.6, 0.985, 0.0, -0.173, 0.0, 0.1, 0.0, 0.0, 0.0, 0.01, 0.0]
    samples_msgs = {t: reg.new(t) for t in {tp.type for tp in TOPICS.values()}}
    cv.fill_odometry(samples_msgs["VehicleOdometry"], x, 1_000_000, np.empty(13))
    cv.fill_motors(samples_msgs["ActuatorMotors"], np.full(6, 0.4), 1, 1)
    for typ, msg in sorted(samples_msgs.items()):
        for _ in range(200):
            reg.decode(typ, reg.encode_like_px4(typ, msg))
        s = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter_ns()
            reg.decode(typ, reg.encode_like_px4(typ, msg))
            s[i] = time.perf_counter_ns() - t0
        out[f"{typ}_encode_decode_median_us"] = float(np.median(s) / 1e3)
    out["worst_message_encode_decode_median_us"] = max(out.values())
    return out


def run() -> dict:
    return codec()


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:<48} {v:.3f}")
