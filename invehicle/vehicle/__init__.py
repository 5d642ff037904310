"""Vehicle profiles (which signals mean what, in SI units) and the vehicle-state estimator."""
