"""The README's example sensor publisher (examples/sensor_publisher.py, shown in full in the README)
delivers what it says to a drone's service side."""

import importlib.util
from pathlib import Path

import numpy as np

from drivers.sensor_source import INPUTS
from drivers.zenoh_io import ZenohIO
from pacnav_onboard.config.settings import ZenohSettings
from tests.test_sensor_contract import Recorder, free_endpoint

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "sensor_publisher.py"


def test_the_readme_shows_the_example_as_it_is():
    code = EXAMPLE.read_text()
    readme = (ROOT / "README.md").read_text()
    assert f"```python\n{code}```" in readme


def test_the_example_reaches_the_service_side_as_a_detection_frame_and_a_scan():
    spec = importlib.util.spec_from_file_location("sensor_publisher", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    endpoint = free_endpoint()
    recorder = Recorder()
    with ZenohIO(ZenohSettings(listen=(endpoint,), connect=()), "uav1") as service, \
            ZenohIO(ZenohSettings(connect=(endpoint,)), "uav1") as sensors, service.subscribe(recorder):
        for channel in INPUTS:
            assert sensors.wait_for_subscriber_of(channel, 10.0)
        example.publish_once(sensors, 1000.0)
        got = dict(recorder.wait(2))
    frame, scan = got["detections"], got["scan"]
    assert frame.t_s == scan.t_s == 1000.0
    np.testing.assert_allclose(frame.positions_flu_m, [[6.0, 1.0, 0.0], [4.0, -3.0, 0.2]])
    np.testing.assert_allclose(frame.covariances_m2[0], np.eye(3) * 0.01)
    assert list(frame.identities) == [-1, -1]
    ahead = np.abs(scan.angles_rad) < 0.1
    assert len(scan.angles_rad) == 360 and np.all(scan.ranges_m[ahead] == np.float32(3.2))
    assert np.all(np.isinf(scan.ranges_m[~ahead])) and scan.range_max_m == 8.0
