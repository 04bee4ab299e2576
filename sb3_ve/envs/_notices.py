"""
Drop gymnasium-robotics' notice about its Adroit hand environments, printed on import.

gymnasium-robotics 1.2.1 to 1.4.2 print, when imported, a notice that the reward functions of
``AdroitHandRelocateDense-v1`` and two other Adroit envs changed. It is a ``print`` to stderr of the
entry for the installed version in ``farama_notifications.notifications["gymnasium_robotics"]``, not a
warning, so a warnings filter cannot catch it. sb3-ve uses none of these envs: importing this module
before gymnasium-robotics removes that one message from the table (every other notification stays).
Once gymnasium-robotics is imported, it has no effect.
"""

from __future__ import annotations

#: the start of the notice's text (the same for every version that prints it)
ADROIT_NOTICE = (
    "AdroitHandRelocateDense-v1, AdroitHandHammerDense-v1, AdroitHandDoorDense-v1 environment's reward functions were updated"
)


def drop_adroit_notice() -> None:
    """Remove the Adroit notice from gymnasium-robotics' entries in ``farama_notifications`` (if installed)."""
    try:
        from farama_notifications import notifications
    except ImportError:  # pragma: no cover - gymnasium-robotics prints nothing without it
        return
    versions = notifications.get("gymnasium_robotics")
    if isinstance(versions, dict):
        notifications["gymnasium_robotics"] = {
            version: message
            for version, message in versions.items()
            if not (isinstance(message, str) and message.startswith(ADROIT_NOTICE))
        }


drop_adroit_notice()
