"""Tactile perception: uint8 GelSight frames -> CableEstimate (DESIGN §7). No backend imports."""
