"""What the product does with what is kept: bridges, vehicles and profiles (catalog), precompute
jobs (precompute) and campaigns of them (campaigns), inventory imports (imports), bridges ahead
of a vehicle (places), the optimum damping and its check (queries), API keys (keys) and the
paper's figures (reproduce).

Imports the store, the formats, the physics and the base modules; never the web layer."""
