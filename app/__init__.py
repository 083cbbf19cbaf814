"""BFD: Bridge-Friendly Damping.  One layer per folder; each imports only the layers below it
(tests/test_layers.py holds them to it, with the contract in pyproject.toml):

    app.cli, app.local, app.server   the commands and the process wiring
    app.api, workers                 the web layer (FastAPI) and the precompute workers (Dask)
    app.service                      the domain operations
    app.store, app.formats           what is kept, and the files people bring
    app.physics                      pure numerics: the beam, the truck, the DAE
    app.settings, app.errors, app.blas, app.keyhash   the base every layer may use
"""
