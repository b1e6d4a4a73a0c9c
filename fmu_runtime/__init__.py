"""What every FMU of the project carries at run time.

* :mod:`fmu_runtime.slave`: the FMI adapter both slaves share
  (:class:`~fmu_runtime.slave.ArraySlave`, over pythonfmu's ``Fmi2Slave``);
* :mod:`fmu_runtime.nn_hybrid_controller` and :mod:`fmu_runtime.constrained_arm`: the two
  slaves, named after their model identifiers (the in-process FMUs, and the source of the
  native FMUs' variable tables);
* ``native/``: the C sources of the FMUs' native libraries: ``fmu_core.c`` (every FMI
  call once), ``fmi2_native.c`` and ``fmi3_native.c`` (the two ABIs over it),
  ``nnhfc_model.h`` (the variable table's types); ``kernels_rt.c``, the few functions of
  numba's runtime the compiled kernels call.

``nnhfc build`` compiles the kernels and the C sources into each FMU's ``binaries/``
(and copies the Python modules, their source, into its ``sources/python/``). The runtime imports
the numerics (:mod:`plant_models`, :mod:`fmu_controller`, whose kernels compile with
:mod:`plant_models.accel`) and nothing of the master, the analyses or the command line;
the numerics import nothing of it.
"""
