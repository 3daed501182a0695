"""Pick the autopilot backend named in the config; each backend's library is imported only when chosen
(mavsdk loads a native library at import)."""

from __future__ import annotations

from pacnav_onboard.config.settings import AutopilotSettings, OnboardConfig

from drivers.autopilot import AutopilotLink


def open_autopilot(settings: AutopilotSettings | OnboardConfig) -> AutopilotLink:
    """The `AutopilotLink` for `settings.backend` (a whole `OnboardConfig` is accepted too); not yet
    connected: enter it with `async with`."""
    if isinstance(settings, OnboardConfig):
        settings = settings.autopilot
    if settings.backend == "pymavlink":
        from drivers.pymavlink_link import PymavlinkLink

        return PymavlinkLink(settings)
    if settings.backend == "mavsdk":
        from drivers.mavsdk_link import MavsdkLink

        return MavsdkLink(settings)
    raise ValueError(f"autopilot.backend: unknown backend {settings.backend!r} (pymavlink, mavsdk)")
