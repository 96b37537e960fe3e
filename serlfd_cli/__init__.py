"""serlfd: reproduce SERLfD (AAAI 2024) with tracked, seeded runs."""

__version__ = "0.1.0"
