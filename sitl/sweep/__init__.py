"""`hexa sweep SPEC`: contact stability against many passive environments.

A sweep flies one scenario many times over a grid or a seeded random sample
of environment and vehicle variations, for each *group* (tank on with each
topology, tank off), and judges every run from the physics' truth
(:mod:`sitl.sweep.verdict`).  A run is fully described by
``(spec, overrides, seed)``: every variation is a list of ``--set``-style
overrides (config keys, and ``scenario.*`` keys), and a failing run is
written out as a scenario file that reproduces it alone
(``hexa sim --scenario FILE``, or :func:`rerun_case`).

Spec files are TOML (``sitl/sweep/specs/*.toml`` are built in)::

    name = "passivity"
    scenario = "contact-10s"          # built-in name or a path (relative to the spec)
    mode = "random"                   # or "grid" (cartesian product of `values`)
    samples = 200                     # random environments (each flown in every group)
    seed = 6
    groups = ["tank:wrench-only", "tank:paper", "no-tank"]
    set = ["controller.rate_hz=250"]  # overrides for every run

    [params.wall_stiffness_N_m]       # a named variation (see PARAMS) ...
    dist = "log_uniform"              # log_uniform | uniform | choice | const
    range = [1e2, 1e5]
    [params.force_N]
    dist = "uniform"
    range = [20.0, 60.0]
    p = 0.2                           # ... applied to 20 % of the environments
    [params."controller.rate_hz"]     # ... or any config / scenario.* key
    dist = "choice"
    values = [100.0, 250.0]

    [plot]
    pairs = [["wall_stiffness_N_m", "wall_damping_Ns_m"]]

Groups: ``tank:wrench-only``, ``tank:paper``, ``no-tank`` (the topology
changes nothing without tank).  Every run flies the default config plus its
overrides, applied in the order spec ``set``, environment, ``sim.seed``,
group; config keys land in the scenario's ``[config]`` table and the true
vehicle's mass/inertia errors in its ``[plant]`` table, so the scenario
alone is the run (``hexa sim --config`` files are not part of a sweep).

Execution: a ``concurrent.futures.ProcessPoolExecutor`` on all cores, or a
Dask distributed cluster (``--dask tcp://host:8786``).  The client builds
and validates every scenario first (a bad spec fails before any work is
sent), workers only fly and judge, so remote workers need the project
installed but not the spec's files.
"""
