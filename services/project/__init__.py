"""The project stage."""
