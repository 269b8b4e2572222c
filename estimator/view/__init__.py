"""``ram view``: the design, a measured map, stations and a live pose in a 3D page in the browser."""
