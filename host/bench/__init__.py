"""Benchmarks run from the host: ``hbox bench estimators`` (motion estimation) and later others."""
