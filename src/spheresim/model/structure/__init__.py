"""The rings' structure: each sphere as a 3D frame of great-circle belts (PyNiteFEA), the
thesis' Chapter 3 static case, modes, and the loads of a flight. See docs/structure.md."""

from .analysis import (
    THESIS_TABLES,
    FlightStructure,
    StaticCase,
    calibrate_belt_width,
    control_bandwidth_hz,
    flight_structure,
    modal_analysis,
    sheet_depth_from_masses,
    thesis_case,
    thesis_table_for,
    unit_solutions,
    with_structure,
)
from .frame import RING_AXES, BoxSection, RingFrame, build_model, ring_frame, ring_frames
from .run import read_trace, run_structure

__all__ = [
    "RING_AXES",
    "THESIS_TABLES",
    "BoxSection",
    "FlightStructure",
    "RingFrame",
    "StaticCase",
    "build_model",
    "calibrate_belt_width",
    "control_bandwidth_hz",
    "flight_structure",
    "modal_analysis",
    "read_trace",
    "ring_frame",
    "ring_frames",
    "run_structure",
    "sheet_depth_from_masses",
    "thesis_case",
    "thesis_table_for",
    "unit_solutions",
    "with_structure",
]
