"""Thin PythonFMU adapters over :mod:`cdl_fmu.core` (one script per FMU, unique stems)."""

#: FMU model name -> slave script stem in this package.
SLAVES = {
    "UnicyclePlant": "unicycle_plant",
    "HighGainObserver": "high_gain_observer",
    "CdlController": "cdl_controller",
    "EllipseReference": "ellipse_reference",
    "PoseSensor": "pose_sensor",
}
