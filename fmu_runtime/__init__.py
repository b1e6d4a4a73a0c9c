"""What every FMU of the project carries at run time.

* :mod:`fmu_runtime.slave`: the FMI adapter both slaves share
  (:class:`~fmu_runtime.slave.ArraySlave`, over pythonfmu's ``Fmi2Slave``);
* :mod:`fmu_runtime.accel`: the kernels' compilation and native entry points;
* ``fmi2_python.c``: the source of the FMI 2.0 binary (``binaries/linux64``);
  ``fmi3_python.c``: the FMI 3.0 one (``binaries/x86_64-linux``), FMI 3.0's functions over
  the same calls; and ``nnhfc_fmi2_boot.py``, the module both load the slave with.

``nnhfc build`` copies the Python modules into each FMU's ``resources/`` and
compiles the C source into its ``binaries/``; nothing here imports the master,
the analyses or the command line.
"""
