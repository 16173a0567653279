"""soma_drake: perceive, plan and build polycube assemblies with a UR5e arm in Drake.

The planning core (`soma_drake.core`) is plain NumPy; Drake enters in the models,
systems, motion and simulation packages.
"""

__version__ = "0.1.0"
