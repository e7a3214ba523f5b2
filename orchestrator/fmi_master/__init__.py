"""The master: a general FMI master that knows nothing of CDL. Loading FMUs (``loader``, ``arrays``,
``pythonfmu_compat``), their binaries and instances (``library``, ``instances``: an FMI 2.0 and an FMI 3.0 instance
from one factory), the system as plain data (``structure``), its execution, wiring, stepping algorithms and plans
(``execution``, ``master``, ``model_exchange``), the compiled loop (``compiled``, ``loop.c``), the generic observers
(``observers``), MPI ranks (``distributed``) and the errors (``errors``). Of ``cdl_fmu`` it takes only the C
compiler's flags (``cdl_fmu.toolchain``). It never imports the application around it (``orchestrator``:
scenarios, the fleet, runs, outputs, the CLI); ``tests/test_layers.py`` holds it to that."""
