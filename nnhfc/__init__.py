"""nnhfc: neural-network hybrid force/position control of a constrained arm.

The numerical core lives in ``plant_models`` (arm, surfaces, contact) and
``fmu_controller`` (network, law); ``cosim`` holds the monolithic reference and
the co-simulation tooling; ``nnhfc.cli`` is the command line.
"""

__version__ = "0.1.0"
