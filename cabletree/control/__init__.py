"""Controllers: grip PD + leaky integrator, pose controllers, model fitting (DESIGN §8).

Pure: state in, command out; no backend or py_trees imports."""
