"""The scenario layer: the model of a scenario file, its fault specs and the sweep file
(msgspec Structs), expressions, loading with one error style. Imports nothing from robots/
or sim_world/: what only they know (controllers, Theorem 1) is passed in."""
