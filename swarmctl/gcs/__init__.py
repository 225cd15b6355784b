"""The ground station: observe and command the swarm, record and analyse flights."""
