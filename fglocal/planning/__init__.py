"""Pre-flight planning: predicted covariance (CRLB), verdict and waypoint information."""
