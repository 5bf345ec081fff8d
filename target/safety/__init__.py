"""Safety: the only code that writes to the device."""

from hapticbox.target.safety.layer import SafetyLayer, SafetyState

__all__ = ["SafetyLayer", "SafetyState"]
