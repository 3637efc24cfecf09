"""objmap: long-term object maps for home and service robots."""

__version__ = "0.1.0"
