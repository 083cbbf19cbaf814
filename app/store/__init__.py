"""What is kept: the database engine and sessions (db), its tables (tables) and the migrations'
runner (migrate); stored rows as physics objects (rows); stored response sets and their
integrity (sets); the host's block files (blockstore, in a directory checked by cachedir), a
stored profile's histories (histories) and the API process's small caches (cache).

Imports only the physics and the base modules (app.settings, app.errors, app.blas, app.keyhash)."""
