"""How drones learn about each other and how the ground station talks to them.

``GossipNode`` (node.py) is the port the agent and the GCS use; it runs over a
``Transport`` (transport.py): ``ZenohTransport`` in the field, ``MemoryTransport`` in
unit tests, with the same behaviour by construction. Messages are in messages.py, key
expressions in keys.py, signing in security.py.
"""
