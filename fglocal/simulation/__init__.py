"""Seeded scenarios, the Cramer-Rao bound and NEES, and Monte Carlo sweeps."""
