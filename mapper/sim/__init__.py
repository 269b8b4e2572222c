"""The simulator: the target as built (``target``), the metrological renderer (``render`` over the closed-form
pixel-area integration of ``pixel_area``), trajectories, the room background, sensor effects (``sensor``),
``ram simulate`` (``simulate``, ``simulate_cmd``), the renderer's own check (``render_check``), the board as a
render layer (``board_layer``) and scoring against the truth (``scoring``).

Only the simulator, the demo, the benchmarks and the tests import this package."""
