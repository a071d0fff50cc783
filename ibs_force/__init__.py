"""ibs-force: force of an ion beam shepherd's plume on space debris, from what a camera sees."""
__version__ = "0.1.0"
