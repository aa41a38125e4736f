"""ipalm: an open knowledge graph of physical object properties for robot manipulation."""

__version__ = "0.1.0"
