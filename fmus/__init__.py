"""C sources of the FMUs, installed as package data (no Python code): ``common/`` (the shared FMI 2.0
glue), one folder per model (``model.c`` + ``config.h``), the vendored FMI 2.0 headers in ``include/``
and the C benchmark harness in ``bench/``. Found at run time by ``nsomo_cosim.resources.fmu_sources``."""
