"""nnhfc: neural-network hybrid force/position control of a constrained arm.

The numerical core lives in ``plant_models`` (arm, surfaces, contact) and
``fmu_controller`` (network, law); ``fmu_runtime`` holds the FMUs, ``cosim`` the
co-simulation engine, ``experiments`` the sweeps, studies, comparison and the monolithic
reference; ``nnhfc.cli`` is the command line (docs/design.md).
"""

__version__ = "0.1.0"
