"""The composition root: each config key's accepted names are its registry's, and the name picks the backend."""

import dataclasses
import typing

import pytest

from drivers.pymavlink_link import PymavlinkLink
from pacnav_onboard.config.settings import AutopilotSettings, OnboardConfig, ServiceSettings
from pacnav_onboard.service.backends import AUTOPILOT_BACKENDS, SENSOR_TRANSPORTS, open_autopilot, open_sensor_io


def accepted(settings_type, key: str) -> set[str]:
    return set(typing.get_args(typing.get_type_hints(settings_type)[key]))


def test_settings_accept_exactly_the_registered_names():
    assert accepted(AutopilotSettings, "backend") == set(AUTOPILOT_BACKENDS)
    assert accepted(ServiceSettings, "sensor_transport") == set(SENSOR_TRANSPORTS)


def test_the_configured_name_picks_the_backend():
    assert isinstance(open_autopilot(OnboardConfig()), PymavlinkLink)


def test_an_unregistered_name_is_an_error_naming_the_key():
    config = OnboardConfig()
    with pytest.raises(ValueError, match=r"autopilot\.backend: unknown backend 'px5'.*pymavlink, mavsdk"):
        open_autopilot(dataclasses.replace(config, autopilot=dataclasses.replace(config.autopilot, backend="px5")))
    with pytest.raises(ValueError, match=r"service\.sensor_transport: unknown backend 'dds'"):
        open_sensor_io(dataclasses.replace(config, service=dataclasses.replace(config.service, sensor_transport="dds")))
