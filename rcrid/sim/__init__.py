"""Fixed-step co-simulation of a discrete controller against a plant: the loop description
(:mod:`~rcrid.sim.loop`), the pure-Python reference (:mod:`~rcrid.sim.reference`), the
results (:mod:`~rcrid.sim.results`), FMU access (:mod:`~rcrid.sim.fmu`), the Python master
(:mod:`~rcrid.sim.master`), the compiled runner's driver (:mod:`~rcrid.sim.runner`) and
the setups that build and run them (:mod:`~rcrid.sim.setup`)."""
