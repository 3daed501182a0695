"""The composition root: the one place that names the service's backends, one registry per port.

A config key picks each backend by name (`autopilot.backend`, `service.sensor_transport`); the names a
key accepts are this registry's (a test keeps the settings' `Literal`s equal to it). A backend's library
is imported only when it is chosen: mavsdk loads a native library at import, zenoh starts threads.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Callable, ContextManager, Mapping, Protocol

from drivers.autopilot import AutopilotLink
from drivers.sensor_source import SensorSource, TelemetrySink
from pacnav_onboard.config.settings import AutopilotSettings, OnboardConfig


class SensorIO(SensorSource, TelemetrySink, Protocol):
    """A transport that carries the sensor inputs in and the telemetry out."""


def _pymavlink(settings: AutopilotSettings) -> AutopilotLink:
    from drivers.pymavlink_link import PymavlinkLink

    return PymavlinkLink(settings)


def _mavsdk(settings: AutopilotSettings) -> AutopilotLink:
    from drivers.mavsdk_link import MavsdkLink

    return MavsdkLink(settings)


def _zenoh(config: OnboardConfig) -> ContextManager[SensorIO]:
    from drivers.zenoh_io import ZenohIO

    return ZenohIO(config.zenoh, config.service.uav)


#: `autopilot.backend` → the link's constructor (not yet connected: enter it with `async with`)
AUTOPILOT_BACKENDS: Mapping[str, Callable[[AutopilotSettings], AutopilotLink]] = MappingProxyType(
    {"pymavlink": _pymavlink, "mavsdk": _mavsdk})

#: `service.sensor_transport` → the transport's session (a context manager)
SENSOR_TRANSPORTS: Mapping[str, Callable[[OnboardConfig], ContextManager[SensorIO]]] = MappingProxyType(
    {"zenoh": _zenoh})


def _chosen(registry: Mapping[str, Callable], key: str, name: str) -> Callable:
    if name not in registry:
        raise ValueError(f"{key}: unknown backend {name!r} (one of: {', '.join(registry)})")
    return registry[name]


def open_autopilot(config: OnboardConfig) -> AutopilotLink:
    return _chosen(AUTOPILOT_BACKENDS, "autopilot.backend", config.autopilot.backend)(config.autopilot)


def open_sensor_io(config: OnboardConfig) -> ContextManager[SensorIO]:
    return _chosen(SENSOR_TRANSPORTS, "service.sensor_transport", config.service.sensor_transport)(config)
