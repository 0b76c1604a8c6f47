"""The shared physics: quaternions, rigid-body kinetics, vehicle descriptions (``vehicles/``),
the T200 thruster, thrust effectiveness and allocation, actuation and link models, and scenarios
(``scenarios/``).

Pure math and file loading; imports only ``interfaces`` of the project (the layering of
docs/design-notes.md, checked by ``make lint``).
"""
