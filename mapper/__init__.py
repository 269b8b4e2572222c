"""mapper: measuring (camera model, detection, calibration, simulation, bundle adjustment)."""
