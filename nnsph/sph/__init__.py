"""Weakly compressible SPH (Becker & Teschner 2007; thesis section 3.1)."""
