"""cdl-fmu: cooperative deterministic learning control of unicycle fleets as FMI 2.0 co-simulation FMUs."""

__version__ = "0.1.0"
