"""Motion estimators: position, velocity and acceleration at the knob from the encoder."""

from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator

__all__ = ["EncoderSpec", "Estimate", "Estimator"]
