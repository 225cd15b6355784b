"""The live map: a web server beside the ground station, and the page it serves."""
