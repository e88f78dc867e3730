"""Test-data makers deliberately independent of dockpose's own simulators.

They share no code with the models they test (no ``dockpose.vision.render``,
no ``dockpose.io`` writers): a chain that passes on their output handles data
as a stranger's tool would make it.
"""
