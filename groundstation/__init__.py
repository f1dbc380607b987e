"""groundstation: the open ground station for long-reach aerial manipulation with a VSL."""

__version__ = "0.1.0"
