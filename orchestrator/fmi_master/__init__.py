"""The master: a general FMI master that knows nothing of CDL. Loading FMUs and their instances (``loader``,
``arrays``, ``instance3``, ``pythonfmu_compat``), the system as plain data (``structure``), its execution, wiring,
stepping algorithms and plans (``execution``, ``master``, ``model_exchange``), the compiled loop (``compiled``,
``loop.c``), the generic observers (``observers``), MPI ranks (``distributed``) and the errors (``errors``). It never
imports the application around it (``orchestrator``: scenarios, the fleet, runs, outputs, the CLI);
``tests/test_layers.py`` holds it to that."""
