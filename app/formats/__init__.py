"""What people bring, read and checked: the contract's JSON shapes (inputs), profile files
(profile_files), bridge inventories (bridge_files), JSON read with bounded depth (json_input),
a profile's drawn outline (outline) and distances on the Earth (geo).

Imports only the physics and the base modules; knows nothing of the database."""
