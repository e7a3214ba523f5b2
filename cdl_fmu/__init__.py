"""cdl-fmu: cooperative deterministic learning control of unicycle fleets as FMI 2.0 and 3.0 FMUs (co-simulation and
model exchange)."""

__version__ = "0.1.0"
