"""What every FMU of the project carries at run time.

* :mod:`fmu_runtime.slave`: the FMI adapter both slaves share
  (:class:`~fmu_runtime.slave.ArraySlave`, over pythonfmu's ``Fmi2Slave``);
* :mod:`fmu_runtime.accel`: the kernels' compilation and native entry points;
* ``fmi2_python.c``: the source of the FMI binary (``binaries/linux64``), and
  ``nnhfc_fmi2_boot.py``, the module it loads the slave with.

``nnhfc build`` copies the Python modules into each FMU's ``resources/`` and
compiles the C source into its ``binaries/``; nothing here imports the master,
the analyses or the command line.
"""
