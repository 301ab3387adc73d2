"""hyt-annotate: offline chain-of-thought annotation of robot demonstrations for HyT."""

__version__ = "0.1.0"
