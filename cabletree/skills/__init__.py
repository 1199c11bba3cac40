"""Skills: stateful, one control cycle per call, usable without a tree. No py_trees imports."""
