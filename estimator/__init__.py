"""estimator: using a mapped RAM (pose tracking, accuracy checks, robot chain, exports) and the ``ram`` command."""
