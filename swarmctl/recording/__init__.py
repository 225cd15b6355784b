"""Flight recordings: the file format (``format``) and the scoring of a recorded flight
(``analyze``), which the simulator, the ground station and the map all stand on."""
