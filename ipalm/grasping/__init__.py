"""Grasp proposals from point clouds, behind the ``sim`` extra: built in the grasping issue."""
