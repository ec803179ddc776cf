"""Simulated pick-and-place deployment: a Franka Panda arm executes grasp–place pairs."""
