"""py_trees behaviours and conditions over the skills, registered by name."""
