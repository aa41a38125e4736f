"""The simulated lab (PyBullet), behind the ``sim`` extra: built in the simulated-lab issue."""
