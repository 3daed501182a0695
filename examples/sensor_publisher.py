"""Feed a drone's pacnav-onboard service from your own sensor drivers, over Zenoh.

Run it beside a service on the same computer (`pacnav-onboard --config uav1.toml` with
`[zenoh] listen = ["tcp/127.0.0.1:7447"]`, `connect = []`): it publishes, ten times a second, what a
neighbour detector and a 2-D LiDAR would report, in the drone's body frame (FLU: x forward, y left,
z up), stamped with the capture time. Replace the two made-up measurements with your drivers' output.

    python examples/sensor_publisher.py
"""

import time

import numpy as np

from drivers.zenoh_io import ZenohIO
from pacnav_onboard.config.settings import ZenohSettings
from pacnav_onboard.core.messages import DetectionFrame, Scan

BEAMS = 360


def publish_once(io: ZenohIO, t_s: float) -> None:
    # Two neighbours seen by the detector: positions in metres (FLU), 10 cm standard deviation each,
    # no identities (-1 for every detection unless the detector tells drones apart).
    neighbours_flu_m = np.array([[6.0, 1.0, 0.0], [4.0, -3.0, 0.2]])
    io.publish_detections(DetectionFrame.isotropic(t_s, neighbours_flu_m, 0.1))
    # A LiDAR scan: beam k at angles_rad[k] (0 = forward, counter-clockwise positive), inf = no return;
    # here a trunk 3.2 m ahead, 8 m maximum range.
    angles_rad = np.linspace(-np.pi, np.pi, BEAMS, endpoint=False)
    ranges_m = np.where(np.abs(angles_rad) < 0.1, 3.2, np.inf)
    io.publish_scan(Scan(t_s, angles_rad, ranges_m, 8.0))


def main() -> None:
    with ZenohIO(ZenohSettings(connect=("tcp/127.0.0.1:7447",)), "uav1") as io:
        while True:
            publish_once(io, time.time())   # the capture time, UNIX seconds: the service judges staleness by it
            time.sleep(0.1)


if __name__ == "__main__":
    main()
