"""The PyBullet simulation backend (DESIGN §5, §6)."""
