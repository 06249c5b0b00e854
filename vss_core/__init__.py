"""vss: visual speech synthesis from captured 3D video."""

__version__ = "0.1.0"
