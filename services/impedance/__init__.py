"""impedance service."""
