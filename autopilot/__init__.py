"""The flight-controller software: control, estimation, navigation, commander, MAVLink.

This package's ``__init__`` imports nothing: ``autopilot.plant_link`` and the other modules of the
common layer (``docs/architecture.md`` "Layers") are imported by the plant (``sitl``) too, and
importing them must not load the flight software.
"""
