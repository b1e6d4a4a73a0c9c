"""The experiments that run on the co-simulation engine (:mod:`cosim`) with this arm:
communication-step sweeps and stability limits (:mod:`~experiments.sweep`,
:mod:`~experiments.stability`), robustness studies (:mod:`~experiments.study`,
:mod:`~experiments.study_report`), the comparison of controllers
(:mod:`~experiments.compare`), the monolithic reference (:mod:`~experiments.reference`),
the benchmark's figures of a run (:mod:`~experiments.summary`) and the plots
(:mod:`~experiments.plots`). They stand above the engine and the numerics and below the
command line (docs/design.md).
"""
