"""The fmpy-based co-simulation master of cdl-fmu: loading, wiring, stepping, recording and the CLI."""
