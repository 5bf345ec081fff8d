"""Device backends: one interface (:mod:`.base`), one simulated Haptic Box (:mod:`.sim`)."""

from hapticbox.target.device.base import Device, DeviceReading, Lifecycle

__all__ = ["Device", "DeviceReading", "Lifecycle"]
